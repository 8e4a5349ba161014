/* fw-node-c: firmware_c's node on a Linux SocketCAN bus, the C twin of fw-node
 * (firmware_py/node.py, firmware_py/busio.py, firmware_py/socketcan.py) for the native
 * profile.
 *
 * The same command line for what it supports (the bus channel, the table and its spec
 * hash, the controller and supervision flags, the trace) and one line naming what it does
 * not (--profile cia402 and its flags, python-can interfaces other than socketcan and
 * udp_multicast). The
 * same loop: the timer work at least every POLL_MS, up to MAX_BATCH frames read before the
 * node answers, only the newest WHEEL_ENC of a batch handled, the trace row of every tick
 * written and flushed at once. The HAL (fw_hal_send) is a write() on the raw CAN socket,
 * or over udp_multicast a datagram as python-can frames it (udp_multicast.c).
 *
 * Linux only (<linux/can.h>); the core it links is the one the MCU build links. */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include <errno.h>
#include <fcntl.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#include "fw_node.h"
#include "udp_multicast.h"

#define PROG "fw-node-c"
#define POLL_MS 2
#define MAX_BATCH 64
#define WHEEL_ENC_ID 0x110u        /* protocol/robot.dbc: BO_ 272 WHEEL_ENC */
#define TABLE_MAX (16u << 20)      /* a .flut of the surface kind is ~190 KiB */
#define UDP_GROUP "239.74.163.2"  /* python-can's default IPv4 group, hil's (hil/bus/channel.py) */
#define VCAN_HINT "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0"

static const char *const trace_columns[FW_TRACE_COLUMNS] = {
    "tick", "state", "mode", "fault", "x", "y", "th", "xr", "yr", "thr",
    "ex", "ey", "eth", "kx", "ky", "kth", "kd", "vc", "wc", "v", "w",
    "tau_r", "tau_l", "drops", "foreign", "lag_us"};
static const char *const state_names[] = {"DISARMED", "ARMED", "FAULT"};
static const char *const fault_names[] = {
    "NONE", "STALE_ENCODER", "BAD_TABLE", "REF_UNDERRUN", "OVERFLOW", "STOPPED",
    "POSE_LOST", "DRIVE", "ENCODER_JUMP", "TRACKING_LOST", "OVERSPEED", "ENCODER_LAG"};
static const char *const stop_names[] = {"braking", "stale encoder", "encoder jump",
                                         "standstill", "timeout", "rearmed"};

/* ---- the command line ------------------------------------------------------------- */

/* An integer FirmwareConfig field, the range controller.CONFIG_BOUNDS gives it. */
typedef struct {
    const char *flag;
    size_t offset;
    long lo, hi;
} int_flag_t;

#define F(flag, field, lo, hi) {flag, offsetof(fw_config_t, field), lo, hi}
static const int_flag_t int_flags[] = {
    F("--stale-ticks", stale_ticks, 1, 1000000),
    F("--lag-ticks", lag_ticks, 0, 1000000),
    F("--lag-tolerance-pct", lag_tolerance_pct, 0, 100),
    F("--telemetry-every", telemetry_every, 1, 1000000),
    F("--pose-gain-q16", pose_gain_q16, 0, 65536),
    F("--pose-gain-theta-q16", pose_gain_theta_q16, 0, 65536),
    F("--pose-spread-ticks", pose_spread_ticks, 1, 10000),
    F("--pose-gate-mm", pose_gate_mm, 0, 1000000),
    F("--pose-gate-limit", pose_gate_limit, 1, 1000000),
    F("--speed-window", speed_window, 1, 256),
    F("--queue-depth", queue_depth, 1, 255),
    F("--status-period-us", status_period_us, 1000, 100000000),
    F("--counter-timeout-us", counter_timeout_us, 0, 100000000),
    F("--max-counter-jump", max_counter_jump, 1, 15),
    F("--max-counts-per-tick", max_counts_per_tick, 1, 1L << 23),
    F("--tracking-window-mm", tracking_window_mm, 0, 1000000),
    F("--tracking-time-ms", tracking_time_ms, 0, 1000000),
    F("--speed-band-pct", speed_band_pct, 1, 100),
    F("--overspeed-margin-pct", overspeed_margin_pct, 0, 1000),
    F("--stop-full-torque-mrad-s", stop_full_torque_mrad_s, 1, 1000000),
    F("--stop-timeout-ms", stop_timeout_ms, 1, 1000000),
};
#undef F
#define N_INT_FLAGS (sizeof int_flags / sizeof int_flags[0])

/* fw-node's flags this node does not have, and why */
static const char *const cia402_flags[] = {
    "--axes-per-node", "--node-ids", "--polarity", "--rated-torque-mnm", "--velocity-every",
    "--sync", "--tpdo-timeout-us", "--sdo-timeout-us", "--enable-timeout-us"};

typedef struct {
    const char *channel, *table, *expect_hex, *trace, *key_file, *freshness_file;
    int allow_no_table, udp, have_channel;
    long auth_fail_limit, auth_window_ms, auth_lockout_ms;
    fw_config_t cfg;
} options_t;

/* fw-node's authentication flags with a number, their ranges */
typedef struct {
    const char *flag;
    size_t offset;
    long lo, hi;
} auth_flag_t;
static const auth_flag_t auth_flags[] = {
    {"--auth-fail-limit", offsetof(options_t, auth_fail_limit), 1, 65535},
    {"--auth-window-ms", offsetof(options_t, auth_window_ms), 0, 4000000},
    {"--auth-lockout-ms", offsetof(options_t, auth_lockout_ms), 0, 4000000},
};

static void usage(FILE *f)
{
    fprintf(f,
        "usage: " PROG " [--channel CH] [--table F.flut] [--expect-spec-sha256 HEX]\n"
        "                 [--allow-no-table] [--mode {fuzzy,classical}] [--trace F.csv]\n"
        "                 [controller and supervision flags of fw-node ...]\n\n"
        "firmware_c's controller node (the C twin of fw-node, native profile) on a Linux\n"
        "SocketCAN bus: it answers every WHEEL_ENC frame with one TORQUE_CMD, takes its\n"
        "reference, origin and ARM/DISARM/REARM commands from the bus (protocol/robot.dbc)\n"
        "and reports its state in FW_STATUS. It starts DISARMED and runs until SIGINT or\n"
        "SIGTERM, then prints a one-line summary.\n\n"
        "bus:\n"
        "  --channel CH             SocketCAN channel, e.g. vcan0 or can0 (default: vcan0);\n"
        "                           udp_multicast: the group (default: " UDP_GROUP ")\n"
        "  --interface {socketcan,udp_multicast}\n"
        "                           SocketCAN, or python-can's udp_multicast (its framing,\n"
        "                           port 43113, hop limit 1); python-can's others: fw-node\n"
        "  --bitrate N              accepted as fw-node does; socketcan takes it from `ip link`\n"
        "  --profile native         the only profile (cia402: use fw-node)\n"
        "table:\n"
        "  --table F.flut           the gain table artifact (lut-gen build), checked as fw-node\n"
        "                           checks it (CRC, format, calibration)\n"
        "  --expect-spec-sha256 HEX refuse a table not built from the spec with this SHA-256\n"
        "  --allow-no-table         start without a usable table: DISARMED, fault BAD_TABLE\n"
        "controller and supervision (fw-node --help says what each does):\n"
        "  --mode {fuzzy,classical} --ref-end {fault,hold,stop}\n"
        "  --pose-gain G  --pose-gain-theta G   (0..1, decimal)\n");
    for (size_t i = 0; i < N_INT_FLAGS; i++)
        fprintf(f, "  %-26s N in %ld..%ld\n", int_flags[i].flag, int_flags[i].lo, int_flags[i].hi);
    fprintf(f,
        "authenticated commands (docs/protocol.md, docs/safety.md):\n"
        "  --key-file F             the node's 128-bit key (32 hex digits): FW_CMD, REF_ORIGIN\n"
        "                           and the segments must be authenticated (SEC_AUTH), except\n"
        "                           DISARM; without it commands are not authenticated\n"
        "  --freshness-file F       with --key-file: the freshness ceiling kept across restarts\n"
        "  --auth-fail-limit N      failures within --auth-window-ms that lock out (default 8)\n"
        "  --auth-window-ms N       (default 1000)\n"
        "  --auth-lockout-ms N      how long a lockout lasts (default 10000)\n"
        "output:\n"
        "  --trace F.csv            one CSV row per control tick (docs/contracts.md)\n\n"
        "Example: " PROG " --channel vcan0 --table build/paper.flut --trace out/fw.csv\n"
        "A missing vcan0 is created with: " VCAN_HINT "\n");
}

static void die_usage(const char *fmt, const char *a, const char *b)
{
    fprintf(stderr, PROG ": error: ");
    fprintf(stderr, fmt, a, b);
    fputc('\n', stderr);
    exit(2);
}

/* Python's int(text) for a plain decimal: optional sign, digits, spaces around */
static int parse_long(const char *text, long *out)
{
    char *end;
    errno = 0;
    long v = strtol(text, &end, 10);
    if (end == text || errno != 0)
        return 0;
    while (*end == ' ' || *end == '\t' || *end == '\n')
        end++;
    if (*end != '\0')
        return 0;
    *out = v;
    return 1;
}

/* fx.parse_fixed(text, 16): round(x * 2**16) of a plain decimal (no exponent) */
static int parse_q16(const char *text, long *out)
{
    const char *s = text;
    while (*s == ' ' || *s == '\t')
        s++;
    int neg = *s == '-';
    if (*s == '+' || *s == '-')
        s++;
    unsigned long long digits = 0, scale = 1;
    int n_digits = 0, in_frac = 0, seen = 0;
    for (; *s && *s != ' ' && *s != '\t' && *s != '\n'; s++) {
        if (*s == '.' && !in_frac) {
            in_frac = 1;
            continue;
        }
        if (*s < '0' || *s > '9')
            return 0;
        if (++n_digits > 15)            /* beyond 64-bit arithmetic below */
            return 0;
        digits = digits * 10u + (unsigned long long)(*s - '0');
        if (in_frac)
            scale *= 10u;
        seen = 1;
    }
    while (*s == ' ' || *s == '\t' || *s == '\n')
        s++;
    if (!seen || *s)
        return 0;
    unsigned long long v = (digits * (1ull << 17) + scale) / (2u * scale);
    *out = neg ? -(long)v : (long)v;
    return 1;
}

/* the index of v in names (FW_MODE_*, FW_REF_END_* are these indices), or exit 2 as
 * argparse's choices do */
static const char *const mode_names[] = {"fuzzy", "classical"};
static const char *const ref_end_names[] = {"fault", "hold", "stop"};

static int32_t choice(const char *flag, const char *v, const char *const *names, int32_t n)
{
    for (int32_t k = 0; k < n; k++)
        if (!strcmp(v, names[k]))
            return k;
    fprintf(stderr, PROG ": error: argument %s: invalid choice: '%s' (choose from", flag, v);
    for (int32_t k = 0; k < n; k++)
        fprintf(stderr, "%s '%s'", k ? "," : "", names[k]);
    fputs(")\n", stderr);
    exit(2);
}

static const char *flag_value(int argc, char **argv, int *i, const char *flag)
{
    size_t n = strlen(flag);
    const char *a = argv[*i];
    if (a[n] == '=')
        return a + n + 1;
    if (*i + 1 >= argc)
        die_usage("argument %s: expected one argument%s", flag, "");
    return argv[++*i];
}

/* an integer flag's value, in lo..hi, or the one-line error argparse would give */
static long int_value(int argc, char **argv, int *i, const char *name, long lo, long hi)
{
    const char *t = flag_value(argc, argv, i, name);
    long v;
    if (!parse_long(t, &v))
        die_usage("argument %s: not an integer: '%s'", name, t);
    if (v < lo || v > hi) {
        fprintf(stderr, PROG ": error: argument %s: %ld is outside %ld..%ld\n", name, v, lo, hi);
        exit(2);
    }
    return v;
}

static void parse_args(int argc, char **argv, options_t *o)
{
    memset(o, 0, sizeof *o);
    o->channel = "vcan0";
    o->auth_fail_limit = 8;
    o->auth_window_ms = 1000;
    o->auth_lockout_ms = 10000;
    fw_config_default(&o->cfg);
    int have_gain = 0, have_gain_th = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        char name[64];
        size_t n = strcspn(a, "=");
        if (n >= sizeof name)
            n = sizeof name - 1;
        memcpy(name, a, n);
        name[n] = '\0';
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            exit(0);
        }
        if (!strcmp(a, "--allow-no-table")) {
            o->allow_no_table = 1;
            continue;
        }
        for (size_t k = 0; k < sizeof cia402_flags / sizeof cia402_flags[0]; k++)
            if (!strcmp(name, cia402_flags[k]))
                die_usage("%s is a --profile cia402 flag: the C node has the native profile "
                          "only (run fw-node for CiA 402 drives)%s", name, "");
        if (!strcmp(name, "--channel")) {
            o->channel = flag_value(argc, argv, &i, name);
            o->have_channel = 1;
        } else if (!strcmp(name, "--table")) {
            o->table = flag_value(argc, argv, &i, name);
        } else if (!strcmp(name, "--expect-spec-sha256")) {
            o->expect_hex = flag_value(argc, argv, &i, name);
        } else if (!strcmp(name, "--trace")) {
            o->trace = flag_value(argc, argv, &i, name);
        } else if (!strcmp(name, "--key-file")) {
            o->key_file = flag_value(argc, argv, &i, name);
        } else if (!strcmp(name, "--freshness-file")) {
            o->freshness_file = flag_value(argc, argv, &i, name);
        } else if (!strncmp(name, "--auth-", 7)) {
            size_t k = 0;
            while (k < sizeof auth_flags / sizeof auth_flags[0] && strcmp(name, auth_flags[k].flag))
                k++;
            if (k == sizeof auth_flags / sizeof auth_flags[0])
                die_usage("unrecognized argument: %s (" PROG " --help lists what it takes)%s",
                          a, "");
            *(long *)(void *)((char *)o + auth_flags[k].offset) =
                int_value(argc, argv, &i, name, auth_flags[k].lo, auth_flags[k].hi);
        } else if (!strcmp(name, "--interface")) {
            const char *v = flag_value(argc, argv, &i, name);
            if (strcmp(v, "socketcan") != 0 && strcmp(v, "udp_multicast") != 0)
                die_usage("--interface %s: the C node speaks socketcan and udp_multicast only "
                          "(python-can's other interfaces need fw-node)%s", v, "");
            o->udp = !strcmp(v, "udp_multicast");
        } else if (!strcmp(name, "--profile")) {
            const char *v = flag_value(argc, argv, &i, name);
            if (!strcmp(v, "cia402"))
                die_usage("--profile cia402: the C node has the native profile only (run "
                          "fw-node for CiA 402 drives)%s%s", "", "");
            if (strcmp(v, "native") != 0)
                die_usage("argument --profile: invalid choice: '%s' (choose from 'native', "
                          "'cia402')%s", v, "");
        } else if (!strcmp(name, "--bitrate")) {
            long v;
            const char *t = flag_value(argc, argv, &i, name);
            if (!parse_long(t, &v))
                die_usage("argument --bitrate: not an integer: '%s'%s", t, "");
            if (v < 10000 || v > 8000000)
                die_usage("argument --bitrate: %s is outside 10000..8000000%s", t, "");
        } else if (!strcmp(name, "--mode")) {
            o->cfg.mode = choice(name, flag_value(argc, argv, &i, name), mode_names, 2);
        } else if (!strcmp(name, "--ref-end")) {
            o->cfg.ref_end = choice(name, flag_value(argc, argv, &i, name), ref_end_names, 3);
        } else if (!strcmp(name, "--pose-gain") || !strcmp(name, "--pose-gain-theta")) {
            int theta = name[11] == '-';
            const char *t = flag_value(argc, argv, &i, name);
            long v;
            if (!parse_q16(t, &v))
                die_usage("argument %s: not a decimal number: '%s'", name, t);
            if (v < 0 || v > 65536)
                die_usage("argument %s: %s is outside 0..1", name, t);
            if (theta) {
                if (have_gain_th++)
                    die_usage("argument %s: not allowed with the other heading gain flag%s", name, "");
                o->cfg.pose_gain_theta_q16 = (int32_t)v;
            } else {
                if (have_gain++)
                    die_usage("argument %s: not allowed with the other pose gain flag%s", name, "");
                o->cfg.pose_gain_q16 = (int32_t)v;
            }
        } else {
            size_t k = 0;
            while (k < N_INT_FLAGS && strcmp(name, int_flags[k].flag) != 0)
                k++;
            if (k == N_INT_FLAGS)
                die_usage("unrecognized argument: %s (" PROG " --help lists what it takes)%s",
                          a, "");
            long v = int_value(argc, argv, &i, name, int_flags[k].lo, int_flags[k].hi);
            if (!strcmp(name, "--pose-gain-q16") && have_gain++)
                die_usage("argument %s: not allowed with the other pose gain flag%s", name, "");
            if (!strcmp(name, "--pose-gain-theta-q16") && have_gain_th++)
                die_usage("argument %s: not allowed with the other heading gain flag%s", name, "");
            *(int32_t *)(void *)((char *)&o->cfg + int_flags[k].offset) = (int32_t)v;
        }
    }
}

/* ---- the bus and the HAL ---------------------------------------------------------- */

typedef struct {
    int fd;
    int udp;                       /* python-can's udp_multicast, not a CAN socket */
    udpmc_t mc;
    unsigned long rx, tx, tx_errors, skipped, superseded;
    char bus_error[160];
} bus_t;

void fw_hal_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    bus_t *b = (bus_t *)ctx;
    struct can_frame f;
    if (b->udp) {
        uint8_t dgram[UDPMC_MAX];
        size_t n = udpmc_pack(dgram, id & CAN_SFF_MASK, data, len > 8 ? 8 : len);
        if (sendto(b->fd, dgram, n, MSG_DONTWAIT, (const struct sockaddr *)b->mc.dest,
                   b->mc.dest_len) == (ssize_t)n)
            b->tx++;
        else
            b->tx_errors++;
        return;
    }
    memset(&f, 0, sizeof f);
    f.can_id = id & CAN_SFF_MASK;
    f.can_dlc = len > 8 ? 8 : len;
    memcpy(f.data, data, f.can_dlc);
    /* a full TX queue must not stop the controller: counted, as fw-node counts it */
    if (write(b->fd, &f, sizeof f) == (ssize_t)sizeof f)
        b->tx++;
    else
        b->tx_errors++;
}

static int open_bus(const char *channel, char *err, size_t errlen)
{
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        snprintf(err, errlen, "cannot open CAN channel '%s' on interface 'socketcan': %s. "
                 "If the channel does not exist, create it: " VCAN_HINT " (a kernel without "
                 "CAN support needs `hil sandbox -- " PROG " ...`)", channel, strerror(errno));
        return -1;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    if (strlen(channel) >= sizeof ifr.ifr_name) {
        snprintf(err, errlen, "cannot open CAN channel '%s': name too long", channel);
        close(fd);
        return -1;
    }
    strcpy(ifr.ifr_name, channel);
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    if (ioctl(fd, SIOCGIFINDEX, &ifr) < 0 ||
        (addr.can_ifindex = ifr.ifr_ifindex,
         bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0)) {
        snprintf(err, errlen, "cannot open CAN channel '%s' on interface 'socketcan': %s. "
                 "If the channel does not exist, create it: " VCAN_HINT, channel,
                 strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

static uint64_t monotonic_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* ---- the table and the trace ------------------------------------------------------ */

static uint8_t *read_table(const char *path, uint32_t *len, int allow_no_table)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        if (allow_no_table)
            return NULL;
        if (errno == ENOENT)
            fprintf(stderr, PROG ": error: table %s: file not found (build it with `lut-gen "
                    "build specs/paper_fis.toml -o build/paper.flut`)\n", path);
        else
            fprintf(stderr, PROG ": error: table %s: cannot read: %s\n", path, strerror(errno));
        exit(2);
    }
    uint8_t *buf = malloc(TABLE_MAX);   /* the host's copy; an MCU links it as const data */
    size_t n = buf ? fread(buf, 1, TABLE_MAX, f) : 0;
    int err = buf == NULL || ferror(f);
    fclose(f);
    if (err) {
        free(buf);
        if (allow_no_table)
            return NULL;
        fprintf(stderr, PROG ": error: table %s: cannot read: %s\n", path, strerror(errno));
        exit(2);
    }
    *len = (uint32_t)n;
    return buf;
}

static FILE *open_trace(const char *path)
{
    FILE *f = fopen(path, "w");
    if (!f) {
        fprintf(stderr, PROG ": error: trace %s: cannot write: %s\n", path, strerror(errno));
        exit(2);
    }
    /* csv.writer's dialect, as fw-node writes it: comma-separated, CRLF */
    for (int i = 0; i < FW_TRACE_COLUMNS; i++)
        fprintf(f, "%s%s", i ? "," : "", trace_columns[i]);
    fputs("\r\n", f);
    fflush(f);
    return f;
}

static void write_row(FILE *f, const int64_t *row)
{
    for (int i = 0; i < FW_TRACE_COLUMNS; i++)
        fprintf(f, "%s%lld", i ? "," : "", (long long)row[i]);
    fputs("\r\n", f);
    fflush(f);          /* a node killed mid-run leaves every tick it ran on disk */
}

static int hex_digit(char ch);

/* ---- the key and the freshness file (firmware_py/node.py: read_key, FreshnessFile) -- */

static void die_file(const char *what, const char *path, const char *why)
{
    fprintf(stderr, PROG ": error: %s %s: %s\n", what, path, why);
    exit(2);
}

static void read_key(const char *path, uint8_t key[16])
{
    char buf[256], msg[128];
    FILE *f = fopen(path, "rb");
    if (!f) {
        snprintf(msg, sizeof msg, "cannot read: %s", strerror(errno));
        die_file("key file", path, msg);
    }
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = '\0';
    char *s = buf, *e = buf + n;
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r')
        s++;
    while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\n' || e[-1] == '\r'))
        e--;
    if (e - s != 32) {
        snprintf(msg, sizeof msg, "a key is 32 hexadecimal digits (128 bits); this one has %d "
                 "characters", (int)(e - s));
        die_file("key file", path, msg);
    }
    for (int i = 0; i < 16; i++) {
        int hi = hex_digit(s[2 * i]), lo = hex_digit(s[2 * i + 1]);
        if (hi < 0 || lo < 0)
            die_file("key file", path, "a key is 32 hexadecimal digits; this one has other "
                     "characters");
        key[i] = (uint8_t)(hi * 16 + lo);
    }
}

static uint32_t read_freshness(const char *path)
{
    char buf[64], msg[128];
    FILE *f = fopen(path, "rb");
    if (!f) {
        if (errno == ENOENT)
            return 0;
        snprintf(msg, sizeof msg, "cannot read: %s", strerror(errno));
        die_file("freshness file", path, msg);
    }
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    fclose(f);
    buf[n] = '\0';
    char *s = buf;
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r')
        s++;
    unsigned long long v = 0;
    int digits = 0;
    while (*s >= '0' && *s <= '9' && digits < 12) {
        v = v * 10u + (unsigned long long)(*s++ - '0');
        digits++;
    }
    while (*s == ' ' || *s == '\t' || *s == '\n' || *s == '\r')
        s++;
    if (!digits || *s || v > FW_FV_MAX)
        die_file("freshness file", path, "not a number in 0..4294967295");
    return (uint32_t)v;
}

static void write_freshness(const char *path, uint32_t value)
{
    char tmp[4096], msg[128];
    snprintf(tmp, sizeof tmp, "%s.tmp", path);
    FILE *f = fopen(tmp, "w");
    if (!f || fprintf(f, "%u\n", value) < 0 || fflush(f) != 0 || fsync(fileno(f)) != 0
        || fclose(f) != 0 || rename(tmp, path) != 0) {
        snprintf(msg, sizeof msg, "cannot write: %s", strerror(errno));
        die_file("freshness file", path, msg);
    }
}

static const char *freshness_path;
static char auth_note[160];       /* printed once the bus is open: a user error stays one line */

/* setup_auth: the key set, the ceiling moved ahead and made durable before the bus opens */
static void setup_auth(const options_t *o, fw_node_t *n)
{
    if (!o->key_file) {
        if (o->freshness_file) {
            fprintf(stderr, PROG ": error: --freshness-file needs --key-file\n");
            exit(2);
        }
        snprintf(auth_note, sizeof auth_note, PROG ": note: commands are not authenticated "
                 "(no --key-file): any node on the bus can arm this robot");
        return;
    }
    if (!o->freshness_file) {
        fprintf(stderr, PROG ": error: --key-file needs --freshness-file F (where the node "
                "keeps its freshness ceiling across restarts)\n");
        exit(2);
    }
    uint8_t key[16];
    read_key(o->key_file, key);
    uint32_t floor = read_freshness(o->freshness_file);
    uint32_t reserved = floor > FW_FV_MAX - 65536u ? FW_FV_MAX : floor + 65536u;
    write_freshness(o->freshness_file, reserved);
    (void)fw_node_set_key(n, key, floor, reserved, (uint32_t)o->auth_fail_limit,
                          (uint32_t)o->auth_window_ms * 1000u,
                          (uint32_t)o->auth_lockout_ms * 1000u);
    memset(key, 0, sizeof key);
    freshness_path = o->freshness_file;
    snprintf(auth_note, sizeof auth_note, PROG ": note: commands are authenticated "
             "(AES-128-CMAC, freshness above %u)", floor);
}

/* ---- the loop --------------------------------------------------------------------- */

static volatile sig_atomic_t stop_signal;

static void on_signal(int signum)
{
    stop_signal = signum;
}

static fw_node_t node;

static void run(bus_t *bus, FILE *trace)
{
    struct pollfd pfd = {bus->fd, POLLIN, 0};
    struct can_frame batch[MAX_BATCH];
    static uint8_t dgram[UDPMC_MAX];
    int64_t row[FW_TRACE_COLUMNS];
    while (!stop_signal && !bus->bus_error[0]) {
        uint64_t now = monotonic_us();
        fw_node_on_timer(&node, now);
        int64_t wait_us = (int64_t)(now + POLL_MS * 1000u) - (int64_t)monotonic_us();
        if (wait_us > 0) {
            int ms = (int)((wait_us + 999) / 1000);
            (void)poll(&pfd, 1, ms < POLL_MS ? ms : POLL_MS);   /* EINTR: the loop sees it */
        }
        int n = 0;
        while (n < MAX_BATCH) {
            ssize_t got = bus->udp ? recv(bus->fd, dgram, sizeof dgram, MSG_DONTWAIT)
                                   : recv(bus->fd, &batch[n], sizeof batch[n], MSG_DONTWAIT);
            if (got < 0) {
                if (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)
                    snprintf(bus->bus_error, sizeof bus->bus_error, "%s", strerror(errno));
                break;
            }
            if (bus->udp) {
                if (udpmc_unpack(dgram, (size_t)got, &batch[n]) == 0)
                    n++;
                else
                    bus->skipped++;       /* not python-can's map of a classic CAN frame */
            } else if (got == (ssize_t)sizeof batch[n]) {
                n++;
            }
        }
        if (bus->bus_error[0])
            break;
        bus->rx += (unsigned long)n;
        int newest = -1;
        for (int i = 0; i < n; i++)
            if (!(batch[i].can_id & CAN_EFF_FLAG) && (batch[i].can_id & CAN_SFF_MASK) == WHEEL_ENC_ID)
                newest = i;
        for (int i = 0; i < n; i++) {
            canid_t id = batch[i].can_id;
            if (id & (CAN_ERR_FLAG | CAN_RTR_FLAG | CAN_EFF_FLAG)) {
                bus->skipped++;
                continue;
            }
            if ((id & CAN_SFF_MASK) == WHEEL_ENC_ID && i != newest) {
                bus->superseded++;
                continue;
            }
            fw_node_on_frame(&node, id & CAN_SFF_MASK, batch[i].data,
                             batch[i].can_dlc > 8 ? 8 : batch[i].can_dlc, monotonic_us());
            if (freshness_path) {
                uint32_t next = fw_node_auth_next_reserve(&node);
                if (next) {       /* durable first, then usable */
                    write_freshness(freshness_path, next);
                    fw_node_auth_reserve(&node, next);
                }
            }
            if (trace && fw_node_trace_row(&node, row))
                write_row(trace, row);
        }
    }
}

static void print_summary(const bus_t *bus)
{
    fw_counters_t c;
    fw_node_counters(&node, &c);
    char hist[96] = "";
    uint32_t first = c.fault_history_len > 5 ? c.fault_history_len - 5 : 0;
    for (uint32_t i = first; i < c.fault_history_len; i++) {
        size_t used = strlen(hist);
        snprintf(hist + used, sizeof hist - used, "%s%s", i > first ? "," : "",
                 c.fault_history[i] < 12 ? fault_names[c.fault_history[i]] : "?");
    }
    printf(PROG ": ticks=%u drops=%u (duplicates=%u) lost=%u foreign=%u max_lag_us=%lld "
           "pose_rejected=%u faults=%u (%s) overflows=%u state=%s",
           c.ticks, c.drops, c.drop_reasons[FW_DROP_DUPLICATE], c.lost, c.foreign,
           (long long)c.max_lag_us, c.pose_rejected, c.faults, hist[0] ? hist : "none",
           c.overflows, c.state < 3 ? state_names[c.state] : "?");
    if (c.fault != FW_FAULT_NONE)
        printf(" fault=%s", c.fault < 12 ? fault_names[c.fault] : "?");
    if (c.stop_result != FW_STOP_NONE || c.stopping)
        printf(" stop=%s after %u periods", c.stop_result < 6 ? stop_names[c.stop_result] : "?",
               c.stop_periods);
    if (node.auth.on) {
        fw_auth_counters_t a;
        fw_node_auth_counters(&node, &a);
        printf(" auth: accepted=%u failed=%u refused=%u unauthenticated=%u lockouts=%u floor=%u",
               a.accepted, a.failed, a.refused, a.unauthenticated, a.lockouts, a.floor);
    }
    printf(" rx=%lu tx=%lu tx_errors=%lu superseded=%lu skipped=%lu\n", bus->rx, bus->tx,
           bus->tx_errors, bus->superseded, bus->skipped);
    fflush(stdout);
}

static int hex_digit(char ch)
{
    if (ch >= '0' && ch <= '9')
        return ch - '0';
    if (ch >= 'a' && ch <= 'f')
        return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F')
        return ch - 'A' + 10;
    return -1;
}

int main(int argc, char **argv)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;      /* no SA_RESTART: poll() returns, the loop ends */
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);

    options_t o;
    parse_args(argc, argv, &o);
    if (!fw_config_ok(&o.cfg)) {
        fprintf(stderr, PROG ": error: the controller flags do not fit this build (queue "
                "depth <= %d, speed window <= %d)\n", FW_QUEUE_MAX, FW_WINDOW_MAX);
        return 2;
    }
    uint8_t expect[32];
    const uint8_t *expect_p = NULL;
    if (o.expect_hex) {
        if (strlen(o.expect_hex) != 64) {
            fprintf(stderr, PROG ": error: --expect-spec-sha256 needs 64 hex digits\n");
            return 2;
        }
        for (int i = 0; i < 32; i++) {
            int hi = hex_digit(o.expect_hex[2 * i]), lo = hex_digit(o.expect_hex[2 * i + 1]);
            if (hi < 0 || lo < 0) {
                fprintf(stderr, PROG ": error: --expect-spec-sha256 needs 64 hex digits\n");
                return 2;
            }
            expect[i] = (uint8_t)(hi * 16 + lo);
        }
        expect_p = expect;
    }
    if (!o.table && !o.allow_no_table) {
        fprintf(stderr, PROG ": error: --table is required (build one with `lut-gen build "
                "specs/paper_fis.toml -o build/paper.flut`), or pass --allow-no-table to "
                "start DISARMED with fault BAD_TABLE\n");
        return 2;
    }
    uint32_t table_len = 0;
    uint8_t *table = o.table ? read_table(o.table, &table_len, o.allow_no_table) : NULL;
    static bus_t bus;
    bus.fd = -1;
    int rc = fw_node_init_expect(&node, &o.cfg, table, table ? table_len : 0, expect_p, &bus);
    if (rc == FW_INIT_BAD_CONFIG) {
        fprintf(stderr, PROG ": error: the controller flags are refused by the core\n");
        return 2;
    }
    if (rc != 0) {
        if (!o.allow_no_table) {
            fprintf(stderr, PROG ": error: table %s is unusable: %s (--allow-no-table starts "
                    "the node DISARMED with fault BAD_TABLE)\n", o.table, fw_table_error_text(&node));
            return 2;
        }
        fprintf(stderr, PROG ": warning: no usable table (%s); staying DISARMED with fault "
                "BAD_TABLE\n", o.table ? fw_table_error_text(&node) : "no --table");
    }
    setup_auth(&o, &node);
    FILE *trace = o.trace ? open_trace(o.trace) : NULL;
    char err[512];
    bus.udp = o.udp;
    if (o.udp && !o.have_channel)
        o.channel = UDP_GROUP;
    if (o.udp)
        bus.fd = udpmc_open(&bus.mc, o.channel, err, sizeof err) == 0 ? bus.mc.fd : -1;
    else
        bus.fd = open_bus(o.channel, err, sizeof err);
    if (bus.fd < 0) {
        fprintf(stderr, PROG ": error: %s\n", err);
        if (trace)
            fclose(trace);
        return 2;
    }
    fprintf(stderr, "%s\n", auth_note);
    run(&bus, trace);
    if (trace)
        fclose(trace);
    close(bus.fd);
    if (bus.bus_error[0])
        fprintf(stderr, PROG ": error: CAN bus '%s' failed: %s\n", o.channel, bus.bus_error);
    print_summary(&bus);
    free(table);
    return bus.bus_error[0] ? 1 : 0;
}
