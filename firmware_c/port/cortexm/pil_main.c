/* Processor-in-the-loop on an emulated Cortex-M (QEMU, semihosting): the node of
 * firmware_c fed the inputs recorded from a firmware_py run (hil/studies/pil.py), its
 * answers written back for comparison, and two marker functions around each input that
 * the tickcount QEMU plugin times in executed instructions.
 *
 *   pil_in.bin   "PIL1", the config (fw_config_t's fields as int32), then per input:
 *                u64 now_us, u32 id, u8 kind (0 frame, 1 timer), u8 len, u8 data[8], u16 0
 *   pil_out.bin  16-byte records: u32 input index, u16 id, u8 len, u8 0, u8 data[8];
 *                id 0xFFFF marks an input that ran a control tick; the last record,
 *                id 0xFFFE, holds the deepest stack seen (bytes, u32 in data).
 * Both in QEMU's working directory. */
#include <stdint.h>
#include <string.h>

#include "fw_node.h"
#include "fw_table.h"
#include "semihost.h"

#define IN_REC 24
#define IN_BATCH 32
#define OUT_REC 16
#define OUT_BATCH 32
#define N_CONFIG ((uint32_t)(sizeof(fw_config_t) / sizeof(int32_t)))
#define STACK_PAINT 0x5AA5C33Cu

extern uint32_t __stack_bottom__, __stack_top__;

static fw_node_t node;
static uint8_t in_buf[IN_REC * IN_BATCH];
static uint8_t out_buf[OUT_REC * OUT_BATCH];
static uint32_t out_n, index_now;
static int32_t out_fd;
volatile uint32_t pil_phase;

/* the markers the plugin times: distinct bodies, so the linker cannot fold the two */
__attribute__((noinline)) void pil_begin(void) { pil_phase = 1u; }
__attribute__((noinline)) void pil_end(void) { pil_phase = 2u; }

static void flush(void)
{
    if (out_n && sh_write(out_fd, out_buf, out_n * OUT_REC) != 0) {
        sh_puts("pil: cannot write pil_out.bin\n");
        sh_exit(1);
    }
    out_n = 0;
}

static void put(uint16_t id, uint8_t len, const uint8_t *data)
{
    uint8_t *r = out_buf + out_n * OUT_REC;
    memset(r, 0, OUT_REC);
    memcpy(r, &index_now, 4);
    memcpy(r + 4, &id, 2);
    r[6] = len;
    memcpy(r + 8, data, len > 8 ? 8 : len);
    if (++out_n == OUT_BATCH)
        flush();
}

void fw_hal_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    (void)ctx;
    put((uint16_t)id, len, data);
}

static void read_all(int32_t fd, void *buf, uint32_t len)
{
    if (sh_read(fd, buf, len) != (int32_t)len) {
        sh_puts("pil: pil_in.bin is short\n");
        sh_exit(1);
    }
}

/* fill the stack below the caller's frame with a pattern, to find the deepest use later */
__attribute__((noinline)) static void paint_stack(void)
{
    uintptr_t sp;
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (uint32_t *p = &__stack_bottom__; (uintptr_t)p + 64u < sp; p++)
        *p = STACK_PAINT;
}

static uint32_t stack_used(void)
{
    uint32_t *p = &__stack_bottom__;
    while (p < &__stack_top__ && *p == STACK_PAINT)
        p++;
    return (uint32_t)((uintptr_t)&__stack_top__ - (uintptr_t)p);
}

int main(void)
{
    paint_stack();
    pil_begin();            /* an empty pair: the markers' own cost */
    pil_end();
    int32_t in = sh_open("pil_in.bin", 0);
    out_fd = sh_open("pil_out.bin", 4);
    if (in < 0 || out_fd < 0) {
        sh_puts("pil: cannot open pil_in.bin / pil_out.bin\n");
        return 1;
    }
    uint8_t head[8];
    read_all(in, head, 8);
    uint32_t n_config;
    memcpy(&n_config, head + 4, 4);
    if (memcmp(head, "PIL1", 4) != 0 || n_config != N_CONFIG) {
        sh_puts("pil: pil_in.bin is not for this build (magic or config size)\n");
        return 1;
    }
    fw_config_t cfg;
    read_all(in, &cfg, sizeof cfg);
    int rc = fw_node_init(&node, &cfg, fw_table, fw_table_len, 0);
    if (rc != 0) {
        sh_puts(rc == FW_INIT_BAD_CONFIG ? "pil: the config is refused\n"
                                         : "pil: the compiled-in table is refused\n");
        return 1;
    }
    for (;;) {
        int32_t got = sh_read(in, in_buf, sizeof in_buf);
        if (got <= 0)
            break;
        for (uint32_t k = 0; k + IN_REC <= (uint32_t)got; k += IN_REC, index_now++) {
            const uint8_t *r = in_buf + k;
            uint64_t now_us;
            uint32_t id;
            memcpy(&now_us, r, 8);
            memcpy(&id, r + 8, 4);
            if (r[12] == 0) {
                pil_begin();
                fw_node_on_frame(&node, id, r + 14, r[13], now_us);
                pil_end();
            } else {
                pil_begin();
                fw_node_on_timer(&node, now_us);
                pil_end();
            }
            /* fw_node_trace_row's condition, without linking the row's assembly (the
             * trace is the host's) */
            if (r[12] == 0 && node.row_ready)
                put(0xFFFFu, 0, r);
        }
    }
    sh_close(in);
    uint32_t used = stack_used();
    put(0xFFFEu, 4, (const uint8_t *)&used);
    flush();
    sh_close(out_fd);
    return 0;
}
