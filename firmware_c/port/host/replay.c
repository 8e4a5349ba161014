/* The PIL program's twin on the host (port/cortexm/pil_main.c): the same recorded inputs
 * (pil_in.bin, hil/studies/pil.py) into the node, the same answers out (pil_out.bin), and
 * the wall time of every call in nanoseconds instead of instructions (times.bin, one
 * uint64 per input), for bench/firmware_c.py's host tick against firmware_py's.
 *   replay IN OUT TIMES TABLE.flut */
#define _POSIX_C_SOURCE 200809L

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fw_node.h"

#define IN_REC 24
#define OUT_REC 16

static fw_node_t node;
static FILE *out;
static uint32_t index_now;

static void put(uint16_t id, uint8_t len, const uint8_t *data)
{
    uint8_t r[OUT_REC];
    memset(r, 0, sizeof r);
    memcpy(r, &index_now, 4);
    memcpy(r + 4, &id, 2);
    r[6] = len;
    memcpy(r + 8, data, len > 8 ? 8 : len);
    fwrite(r, 1, sizeof r, out);
}

void fw_hal_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    (void)ctx;
    put((uint16_t)id, len, data);
}

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static uint8_t *slurp(const char *path, long *len)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return NULL;
    fseek(f, 0, SEEK_END);
    *len = ftell(f);
    fseek(f, 0, SEEK_SET);
    uint8_t *b = malloc((size_t)*len + 1);
    if (b && fread(b, 1, (size_t)*len, f) != (size_t)*len) {
        free(b);
        b = NULL;
    }
    fclose(f);
    return b;
}

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: replay IN OUT TIMES TABLE.flut\n");
        return 2;
    }
    long in_len, table_len;
    uint8_t *in = slurp(argv[1], &in_len), *table = slurp(argv[4], &table_len);
    out = fopen(argv[2], "wb");
    FILE *times = fopen(argv[3], "wb");
    if (!in || !table || !out || !times) {
        fprintf(stderr, "replay: cannot read or write the files\n");
        return 2;
    }
    uint32_t n_config;
    memcpy(&n_config, in + 4, 4);
    long head = 8 + (long)sizeof(fw_config_t);
    if (in_len < head || memcmp(in, "PIL1", 4) != 0 ||
        n_config != sizeof(fw_config_t) / sizeof(int32_t)) {
        fprintf(stderr, "replay: %s is not for this build\n", argv[1]);
        return 2;
    }
    fw_config_t cfg;
    memcpy(&cfg, in + 8, sizeof cfg);
    if (fw_node_init(&node, &cfg, table, (uint32_t)table_len, NULL) != 0) {
        fprintf(stderr, "replay: the node refuses the config or the table\n");
        return 2;
    }
    int64_t row[FW_TRACE_COLUMNS];
    for (long k = head; k + IN_REC <= in_len; k += IN_REC, index_now++) {
        const uint8_t *r = in + k;
        uint64_t now_us, t0, t1;
        uint32_t id;
        memcpy(&now_us, r, 8);
        memcpy(&id, r + 8, 4);
        if (r[12] == 0) {
            t0 = now_ns();
            fw_node_on_frame(&node, id, r + 14, r[13], now_us);
            t1 = now_ns();
            if (fw_node_trace_row(&node, row))
                put(0xFFFFu, 0, r);
        } else {
            t0 = now_ns();
            fw_node_on_timer(&node, now_us);
            t1 = now_ns();
        }
        uint64_t dt = t1 - t0;
        fwrite(&dt, sizeof dt, 1, times);
    }
    uint32_t none = 0;
    put(0xFFFEu, 4, (const uint8_t *)&none);
    fclose(out);
    fclose(times);
    free(in);
    free(table);
    return 0;
}
