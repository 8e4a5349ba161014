/* python-can's udp_multicast framing (udp_multicast.h). The sender's timestamp is no part
 * of the frame: python-can's receiver replaces it with the kernel's receive time, so this
 * node sends 0.0 (float64: 0xcb and eight zero bytes, no floating point here) and skips the
 * one it receives. A map key this node does not know is skipped; a value it cannot skip
 * (an array, a map, an extension) makes the datagram malformed, as does a frame of more
 * than 8 data bytes (CAN FD): the caller counts it, as fw-node counts what it skips. */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include "udp_multicast.h"

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

int udpmc_open(udpmc_t *u, const char *group, char *err, size_t errlen)
{
    /* per family: the group (sendto's destination), the wildcard address bound to the
     * port, the membership request and the socket options that take them */
    struct sockaddr_in a4, any4;
    struct sockaddr_in6 a6, any6;
    struct ip_mreq req4;
    struct ipv6_mreq req6;
    const void *any, *req;
    socklen_t any_len, req_len;
    int level, hops_opt, join_opt, one = 1, hops = 1;
    memset(&a4, 0, sizeof a4);
    memset(&a6, 0, sizeof a6);
    memset(&any4, 0, sizeof any4);
    memset(&any6, 0, sizeof any6);
    u->fd = -1;
    if (inet_pton(AF_INET, group, &a4.sin_addr) == 1) {
        u->family = a4.sin_family = any4.sin_family = AF_INET;
        a4.sin_port = any4.sin_port = htons(UDPMC_PORT);
        memcpy(u->dest, &a4, sizeof a4);
        u->dest_len = sizeof a4;
        req4.imr_multiaddr = a4.sin_addr;
        req4.imr_interface.s_addr = htonl(INADDR_ANY);
        any = &any4, any_len = sizeof any4, req = &req4, req_len = sizeof req4;
        level = IPPROTO_IP, hops_opt = IP_MULTICAST_TTL, join_opt = IP_ADD_MEMBERSHIP;
    } else if (inet_pton(AF_INET6, group, &a6.sin6_addr) == 1) {
        u->family = a6.sin6_family = any6.sin6_family = AF_INET6;
        a6.sin6_port = any6.sin6_port = htons(UDPMC_PORT);
        memcpy(u->dest, &a6, sizeof a6);
        u->dest_len = sizeof a6;
        req6.ipv6mr_multiaddr = a6.sin6_addr;
        req6.ipv6mr_interface = 0;
        any = &any6, any_len = sizeof any6, req = &req6, req_len = sizeof req6;
        level = IPPROTO_IPV6, hops_opt = IPV6_MULTICAST_HOPS, join_opt = IPV6_JOIN_GROUP;
    } else {
        snprintf(err, errlen, "--channel %s is no multicast group address (udp_multicast: "
                 "e.g. 239.74.163.2)", group);
        return -1;
    }
    u->fd = socket(u->family, SOCK_DGRAM, 0);
    /* as python-can's GeneralPurposeUdpMulticastBus: hop limit, shared port, any
     * interface, then the group */
    if (u->fd < 0
        || setsockopt(u->fd, level, hops_opt, &hops, sizeof hops) < 0
        || setsockopt(u->fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one) < 0
        || setsockopt(u->fd, SOL_SOCKET, SO_REUSEPORT, &one, sizeof one) < 0
        || bind(u->fd, (const struct sockaddr *)any, any_len) < 0
        || setsockopt(u->fd, level, join_opt, req, req_len) < 0) {
        snprintf(err, errlen, "cannot join multicast group %s on interface 'udp_multicast': "
                 "%s (a network without a multicast route needs `ip route add 224.0.0.0/4 "
                 "dev lo`, as hil's private network namespace has)", group, strerror(errno));
        if (u->fd >= 0)
            close(u->fd);
        u->fd = -1;
        return -1;
    }
    return 0;
}

/* ---- msgpack, the little of it python-can's map needs --------------------------------- */

static size_t put_str(uint8_t *p, const char *s)
{
    size_t n = strlen(s);               /* every key is shorter than 32: a fixstr */
    p[0] = (uint8_t)(0xa0u | n);
    memcpy(p + 1, s, n);
    return n + 1;
}

static size_t put_uint(uint8_t *p, uint32_t v)
{
    if (v < 0x80u) {
        p[0] = (uint8_t)v;
        return 1;
    }
    if (v < 0x100u) {
        p[0] = 0xcc;
        p[1] = (uint8_t)v;
        return 2;
    }
    if (v < 0x10000u) {
        p[0] = 0xcd;
        p[1] = (uint8_t)(v >> 8);
        p[2] = (uint8_t)v;
        return 3;
    }
    p[0] = 0xce;
    for (int i = 0; i < 4; i++)
        p[1 + i] = (uint8_t)(v >> (24 - 8 * i));
    return 5;
}

size_t udpmc_pack(uint8_t *out, uint32_t id, const uint8_t *data, uint8_t len)
{
    /* pack_message's keys in its order; msgpack.packb(use_bin_type=True) writes the same */
    static const char *const false_keys[] = {"is_fd", "bitrate_switch", "error_state_indicator"};
    uint8_t *p = out;
    *p++ = 0x8b;                        /* fixmap of 11 */
    p += put_str(p, "timestamp");
    *p++ = 0xcb;
    memset(p, 0, 8);
    p += 8;
    p += put_str(p, "arbitration_id");
    p += put_uint(p, id);
    p += put_str(p, "is_extended_id");
    *p++ = 0xc2;
    p += put_str(p, "is_remote_frame");
    *p++ = 0xc2;
    p += put_str(p, "is_error_frame");
    *p++ = 0xc2;
    p += put_str(p, "channel");
    *p++ = 0xc0;
    p += put_str(p, "dlc");
    p += put_uint(p, len);
    p += put_str(p, "data");
    *p++ = 0xc4;                        /* bin 8 */
    *p++ = len;
    memcpy(p, data, len);
    p += len;
    for (size_t k = 0; k < 3; k++) {
        p += put_str(p, false_keys[k]);
        *p++ = 0xc2;
    }
    return (size_t)(p - out);
}

typedef struct {
    const uint8_t *p, *end;
} reader_t;

enum { V_NIL, V_BOOL, V_INT, V_FLOAT, V_BYTES };
typedef struct {
    int type;
    int64_t i;                          /* V_BOOL, V_INT (a uint64 beyond int64: -1) */
    const uint8_t *bytes;               /* V_BYTES: str or bin */
    size_t n;
} value_t;

static int take(reader_t *r, size_t n, const uint8_t **at)
{
    if ((size_t)(r->end - r->p) < n)
        return -1;
    *at = r->p;
    r->p += n;
    return 0;
}

static uint64_t be(const uint8_t *p, size_t n)
{
    uint64_t v = 0;
    for (size_t i = 0; i < n; i++)
        v = v << 8 | p[i];
    return v;
}

static int value(reader_t *r, value_t *v)
{
    const uint8_t *q;
    uint8_t t;
    size_t n = 0;
    if (take(r, 1, &q))
        return -1;
    t = q[0];
    memset(v, 0, sizeof *v);
    if (t <= 0x7f || t >= 0xe0) {                         /* fixint, negative fixint */
        v->type = V_INT;
        v->i = t <= 0x7f ? t : (int64_t)t - 256;
        return 0;
    }
    if (t == 0xc0)
        return 0;                                         /* V_NIL */
    if (t == 0xc2 || t == 0xc3) {
        v->type = V_BOOL;
        v->i = t == 0xc3;
        return 0;
    }
    if (t >= 0xcc && t <= 0xd3) {                          /* uint 8..64, int 8..64 */
        size_t w = (size_t)1 << ((t - 0xcc) & 3);
        uint64_t u;
        if (take(r, w, &q))
            return -1;
        u = be(q, w);
        v->type = V_INT;
        if (t <= 0xcf)
            v->i = u > (uint64_t)INT64_MAX ? -1 : (int64_t)u;
        else
            v->i = w == 8 ? (int64_t)u : (int64_t)(u ^ (UINT64_C(1) << (8 * w - 1)))
                                         - ((int64_t)1 << (8 * w - 1));
        return 0;
    }
    if (t == 0xca || t == 0xcb) {                          /* float 32, 64: skipped */
        v->type = V_FLOAT;
        return take(r, t == 0xca ? 4 : 8, &q);
    }
    if (t >= 0xa0 && t <= 0xbf)
        n = t & 0x1fu;
    else if (t == 0xd9 || t == 0xc4) {
        if (take(r, 1, &q))
            return -1;
        n = q[0];
    } else if (t == 0xda || t == 0xc5) {
        if (take(r, 2, &q))
            return -1;
        n = (size_t)be(q, 2);
    } else if (t == 0xdb || t == 0xc6) {
        if (take(r, 4, &q))
            return -1;
        n = (size_t)be(q, 4);
    } else {
        return -1;                                        /* array, map, ext: not a Message */
    }
    v->type = V_BYTES;
    v->n = n;
    return take(r, n, &v->bytes);
}

static int key_is(const value_t *k, const char *name)
{
    return k->type == V_BYTES && k->n == strlen(name) && !memcmp(k->bytes, name, k->n);
}

int udpmc_unpack(const uint8_t *buf, size_t n, struct can_frame *f)
{
    reader_t r = {buf, buf + n};
    const uint8_t *q;
    size_t entries;
    int ext = 0, rtr = 0, err = 0, fd = 0;
    int64_t id = 0;
    memset(f, 0, sizeof *f);
    if (take(&r, 1, &q))
        return -1;
    if (q[0] >= 0x80 && q[0] <= 0x8f) {
        entries = q[0] & 0x0fu;
    } else if (q[0] == 0xde) {
        if (take(&r, 2, &q))
            return -1;
        entries = (size_t)be(q, 2);
    } else {
        return -1;
    }
    for (size_t e = 0; e < entries; e++) {
        value_t k, v;
        if (value(&r, &k) || value(&r, &v))
            return -1;
        if (key_is(&k, "arbitration_id")) {
            if (v.type != V_INT || v.i < 0 || v.i > 0x1fffffff)
                return -1;
            id = v.i;
        } else if (key_is(&k, "is_extended_id") && v.type == V_BOOL) {
            ext = (int)v.i;
        } else if (key_is(&k, "is_remote_frame") && v.type == V_BOOL) {
            rtr = (int)v.i;
        } else if (key_is(&k, "is_error_frame") && v.type == V_BOOL) {
            err = (int)v.i;
        } else if (key_is(&k, "is_fd") && v.type == V_BOOL) {
            fd = (int)v.i;
        } else if (key_is(&k, "data")) {
            if (v.type != V_BYTES || v.n > 8)
                return -1;
            memcpy(f->data, v.bytes, v.n);
            f->can_dlc = (uint8_t)v.n;
        }
    }
    if (r.p != r.end || fd)
        return -1;
    f->can_id = (canid_t)id | (ext ? CAN_EFF_FLAG : 0u) | (rtr ? CAN_RTR_FLAG : 0u)
                | (err ? CAN_ERR_FLAG : 0u);
    if (!ext && id > 0x7ff)
        return -1;
    return 0;
}
