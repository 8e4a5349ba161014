/* python-can's udp_multicast bus for fw-node-c (can/interfaces/udp_multicast): each CAN
 * frame is one UDP datagram to a multicast group (IPv4 or IPv6) on port 43113, hop limit 1,
 * holding a msgpack map of the Message's fields (utils.pack_message). */
#ifndef UDP_MULTICAST_H
#define UDP_MULTICAST_H

#include <stddef.h>
#include <stdint.h>

#include <linux/can.h>

#define UDPMC_PORT 43113           /* UdpMulticastBus's default port */
#define UDPMC_MAX 4096             /* GeneralPurposeUdpMulticastBus.max_buffer */

typedef struct {
    int fd;
    int family;                    /* AF_INET or AF_INET6 */
    unsigned char dest[28];        /* the group's sockaddr_in / sockaddr_in6 */
    unsigned dest_len;
} udpmc_t;

/* joins `group` (an address such as 239.74.163.2 or ff15:...): 0, or -1 with err filled */
int udpmc_open(udpmc_t *u, const char *group, char *err, size_t errlen);
/* the frame as python-can packs it, into out[UDPMC_MAX]: its length */
size_t udpmc_pack(uint8_t *out, uint32_t id, const uint8_t *data, uint8_t len);
/* one received datagram as a SocketCAN frame (EFF/RTR/ERR flags from the map's booleans):
 * 0, or -1 for a datagram that is no such map or a frame beyond classic CAN */
int udpmc_unpack(const uint8_t *buf, size_t n, struct can_frame *f);

#endif
