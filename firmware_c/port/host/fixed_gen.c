/* The MCU's fixed build (cortexm.mk FIXED=1) at build time: the table read and checked on
 * the build machine by the core's own reader, calibration and supervision (the same code
 * as at a node's start-up, built with the MCU's capacities and kinds), and the results
 * written as const C data, so that the MCU links neither the .flut parser nor the
 * calibration arithmetic (fw_fixed.h; controller.c's fw_node_init under FW_FIXED).
 *   fixed_gen TABLE.flut [field=value ...] > fw_fixed.h
 * field=value: a FirmwareConfig field (fw_config_t's names, ref_end by its index); the
 * others keep FirmwareConfig's defaults. A config or table the node refuses is refused
 * here, one line and exit 2.
 * Built again with -DFW_FIXED_CHECK='"fw_fixed.h"', the same command checks instead that
 * the header holds exactly what the start-up computes (exit 1 and the part that differs
 * if not): every build of cortexm.mk's FIXED=1 runs it, so a field the printer below
 * forgets cannot pass as zero. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fw_node.h"
#include "lut.h"
#include "lut_table.h"

static const char *const FIELDS[] = {
    "mode", "stale_ticks", "lag_ticks", "lag_tolerance_pct", "telemetry_every",
    "pose_gain_q16", "pose_gain_theta_q16", "pose_spread_ticks", "pose_gate_mm",
    "pose_gate_limit", "speed_window", "queue_depth", "ref_end", "status_period_us",
    "counter_timeout_us", "max_counter_jump", "max_counts_per_tick", "tracking_window_mm",
    "tracking_time_ms", "speed_band_pct", "overspeed_margin_pct", "stop_full_torque_mrad_s",
    "stop_timeout_ms"};
#define N_FIELDS (sizeof FIELDS / sizeof FIELDS[0])

static fw_node_t node;

/* the table's bytes the tick reads, from the first to the CRC (the header, the inputs'
 * and the calibration records are read at start-up only): the offsets from there */
static uint32_t runtime_start(const fw_artifact_t *a)
{
    uint32_t base = a->len - 4u;
    int k, i;
#define LOW(x) (base = (x) < base ? (x) : base)
    if (a->kind == FW_KIND_SURFACE) {
        for (k = 0; k < 4; k++) {
            for (i = 0; i < a->u.gain[k].n_axes; i++)
                LOW(a->u.gain[k].bp_off[i]);
            LOW(a->u.gain[k].val_off);
        }
        return base;
    }
    LOW(a->piece_off);
    LOW(a->rule_off);
    for (k = 0; k < a->n_shapes; k++)
        if (a->kind == FW_KIND_RULES) {
            for (i = 0; i < a->u.rshape[k].n_axes; i++)
                LOW(a->u.rshape[k].bp_off[i]);
            LOW(a->u.rshape[k].val_off);
        } else {
            LOW(a->u.xshape[k].knot_off);
            LOW(a->u.xshape[k].mu_off);
        }
#undef LOW
    return base;
}

static void rebase(fw_artifact_t *a, uint32_t base)
{
    int k, i;
    a->len -= base + 4u;
    a->cal_off = 0;
    a->n_cal = 0;
    if (a->kind == FW_KIND_SURFACE) {
        for (k = 0; k < 4; k++) {
            for (i = 0; i < a->u.gain[k].n_axes; i++)
                a->u.gain[k].bp_off[i] -= base;
            a->u.gain[k].val_off -= base;
        }
        return;
    }
    a->piece_off -= base;
    a->rule_off -= base;
    for (k = 0; k < a->n_shapes; k++)
        if (a->kind == FW_KIND_RULES) {
            for (i = 0; i < a->u.rshape[k].n_axes; i++)
                a->u.rshape[k].bp_off[i] -= base;
            a->u.rshape[k].val_off -= base;
        } else {
            a->u.xshape[k].knot_off -= base;
            a->u.xshape[k].mu_off -= base;
        }
}

#ifdef FW_FIXED_CHECK
#include FW_FIXED_CHECK

static int same(const char *what, const void *fixed, const void *parsed, size_t size)
{
    if (memcmp(fixed, parsed, size) == 0)
        return 1;
    fprintf(stderr, "fixed_gen: error: the generated %s differs from the start-up's\n", what);
    return 0;
}

static int check(const fw_config_t *cfg, const fw_artifact_t *art, const uint8_t *bytes)
{
    fw_artifact_t fixed;
    uint32_t crc = lut_crc32(bytes, art->len);
    memset(&fixed, 0, sizeof fixed);
    memcpy(&fixed, &fw_fixed_art, sizeof fixed);
    fixed.data = art->data;
    return same("config", &fw_fixed_config, cfg, sizeof *cfg)
        && same("table", &fixed, art, sizeof fixed)
        && same("table's length", &(uint32_t){sizeof fw_fixed_image}, &art->len, 4)
        && same("table's bytes", fw_fixed_image, bytes, art->len)
        && same("table's CRC", &fw_fixed_crc, &crc, 4)
        && same("calibration", &fw_fixed_cal, &node.cal, sizeof node.cal)
        && same("supervision", &fw_fixed_sup, &node.sup, sizeof node.sup) ? 0 : 1;
}
#endif

void fw_hal_send(void *ctx, uint32_t id, const uint8_t *data, uint8_t len)
{
    (void)ctx, (void)id, (void)data, (void)len;
}

typedef struct {
    const char *name;
    int64_t v;
} field_t;
#define F(p, x) {#x, (p)->x}

static void fields(const field_t *f, int n)
{
    int k;
    for (k = 0; k < n; k++)
        printf("    .%s = INT64_C(%lld),\n", f[k].name, (long long)f[k].v);
}

static void words(const char *name, const uint32_t *v, int n)
{
    int k;
    printf(".%s = {", name);
    for (k = 0; k < n; k++)
        printf("%s%lu", k ? ", " : "", (unsigned long)v[k]);
    printf("}");
}

#define ARR(name, arr, n)                                                                 \
    do {                                                                                  \
        int k_;                                                                           \
        printf("    .%s = {", name);                                                      \
        for (k_ = 0; k_ < (n); k_++)                                                      \
            printf("%s%lld", k_ ? ", " : "", (long long)(arr)[k_]);                       \
        printf("},\n");                                                                   \
    } while (0)

static void table(const fw_table_t *t)
{
    uint32_t v[3];
    int a;
    printf("{.n_axes = %u, ", t->n_axes);
    for (a = 0; a < 3; a++)
        v[a] = t->axes[a];
    words("axes", v, 3);
    for (a = 0; a < 3; a++)
        v[a] = t->count[a];
    printf(", ");
    words("count", v, 3);
    printf(", ");
    words("bp_off", t->bp_off, 3);
    printf(", .val_off = %lu, ", (unsigned long)t->val_off);
    words("stride", t->stride, 3);
    printf(", .shift = %u, .u16 = %u}", t->shift, t->u16);
}

int main(int argc, char **argv)
{
    fw_config_t cfg;
    fw_artifact_t art;
    const fw_artifact_t *a = &art;
    const fw_calibration_t *c = &node.cal;
    const fw_supervisor_t *s = &node.sup;
    uint8_t *data;
    long len;
    int k, rc;
    uint32_t base, i;
    FILE *f;
    if (argc < 2) {
        fprintf(stderr, "usage: fixed_gen TABLE.flut [field=value ...]\n");
        return 2;
    }
    fw_config_default(&cfg);
    for (k = 2; k < argc; k++) {
        const char *eq = strchr(argv[k], '=');
        size_t i;
        char *end;
        long v;
        for (i = 0; eq && i < N_FIELDS; i++)
            if (strlen(FIELDS[i]) == (size_t)(eq - argv[k])
                && strncmp(FIELDS[i], argv[k], (size_t)(eq - argv[k])) == 0)
                break;
        if (!eq || i == N_FIELDS) {
            fprintf(stderr, "fixed_gen: error: %s is not field=value of FirmwareConfig\n",
                    argv[k]);
            return 2;
        }
        v = strtol(eq + 1, &end, 10);
        if (*end != '\0' || end == eq + 1 || v < INT32_MIN || v > INT32_MAX) {
            fprintf(stderr, "fixed_gen: error: %s: not a 32-bit integer\n", argv[k]);
            return 2;
        }
        ((int32_t *)&cfg)[i] = (int32_t)v;
    }
    f = fopen(argv[1], "rb");
    if (!f || fseek(f, 0, SEEK_END) != 0 || (len = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fprintf(stderr, "fixed_gen: error: cannot read %s\n", argv[1]);
        return 2;
    }
    data = malloc((size_t)len + 1);
    if (!data || fread(data, 1, (size_t)len, f) != (size_t)len) {
        fprintf(stderr, "fixed_gen: error: cannot read %s\n", argv[1]);
        return 2;
    }
    fclose(f);
    rc = fw_node_init(&node, &cfg, data, (uint32_t)len, 0);
    if (rc == FW_INIT_BAD_CONFIG) {
        fprintf(stderr, "fixed_gen: error: the config is refused (FirmwareConfig.problems(), "
                        "or beyond the build's capacities)\n");
        return 2;
    }
    if (rc != 0) {
        fprintf(stderr, "fixed_gen: error: %s: the table is refused: %s\n", argv[1],
                fw_table_error_text(&node));
        return 2;
    }
    base = runtime_start(&node.art);
    art = node.art;
    rebase(&art, base);
#ifdef FW_FIXED_CHECK
    rc = check(&cfg, &art, data + base);
    free(data);
    return rc;
#endif
    printf("/* generated by firmware_c/port/host/fixed_gen.c from %s: do not edit.\n"
           " * The node's config, its table as parsed, calibration and supervision, as the\n"
           " * node's start-up computes them, and the table's bytes that the tick reads (those\n"
           " * from offset %lu to the CRC; the offsets from there): fw_node.h FW_FIXED. */\n",
           argv[1], (unsigned long)base);
    printf("#include \"fw_node.h\"\n\nconst uint8_t fw_fixed_image[%lu] = {",
           (unsigned long)art.len);
    for (i = 0; i < art.len; i++)
        printf("%s%u", i % 16 ? ", " : i ? ",\n    " : "\n    ", data[base + i]);
    printf("};\n\nconst uint32_t fw_fixed_crc = 0x%08lxu;\n\n",
           (unsigned long)lut_crc32(data + base, art.len));
    printf("const fw_config_t fw_fixed_config = {");
    for (k = 0; k < (int)N_FIELDS; k++)
        printf("%s%ld", k ? ", " : "", (long)((const int32_t *)&cfg)[k]);
    printf("};\n\nconst fw_artifact_t fw_fixed_art = {\n");
    printf("    .data = fw_fixed_image, .len = %luu, .kind = %u,\n", (unsigned long)a->len,
           a->kind);
    ARR("spec_sha256", a->spec_sha256, 32);
    ARR("mag", a->mag, 3);
    ARR("in_lo", a->in_lo, 3);
    ARR("in_hi", a->in_hi, 3);
    ARR("in_sh", a->in_sh, 3);
    ARR("n_sets", a->n_sets, 3);
    printf("    .piece_off = %lu, .n_pieces = %u, .rule_off = %lu, .n_rules = %u,\n",
           (unsigned long)a->piece_off, a->n_pieces, (unsigned long)a->rule_off, a->n_rules);
    printf("    .rules_grid = %u,\n", a->rules_grid);
    ARR("rule_stride", a->rule_stride, 3);
    ARR("out_lo", a->out_lo, 4);
    ARR("out_span", a->out_span, 4);
    ARR("out_sets", a->out_sets, 4);
    ARR("out_shape", a->out_shape, 4);
    printf("    .n_shapes = %u,\n", a->n_shapes);
    if (a->kind == FW_KIND_SURFACE) {
        printf("    .u = {.gain = {");
        for (k = 0; k < 4; k++) {
            printf(k ? ",\n        " : "");
            table(&a->u.gain[k]);
        }
        printf("}},\n");
    } else if (a->kind == FW_KIND_RULES) {
        printf("    .u = {.rshape = {");
        for (k = 0; k < a->n_shapes; k++) {
            printf(k ? ",\n        " : "");
            table(&a->u.rshape[k]);
        }
        printf("}},\n");
    } else {
        printf("    .u = {.xshape = {");
        for (k = 0; k < a->n_shapes; k++)
            printf("%s{.n_knots = %u, .n_sets = %u, .knot_off = %lu, .mu_off = %lu}",
                   k ? ",\n        " : "", a->u.xshape[k].n_knots, a->u.xshape[k].n_sets,
                   (unsigned long)a->u.xshape[k].knot_off, (unsigned long)a->u.xshape[k].mu_off);
        printf("}},\n");
    }
    printf("    .cal_off = %lu, .n_cal = %u};\n\n", (unsigned long)a->cal_off, a->n_cal);
    {
        const field_t cal[] = {
            F(c, enc_mask), F(c, enc_half), F(c, period_us), F(c, kv), F(c, kw),
            F(c, th48_per_count), F(c, m_per_count_q48), F(c, rate_q16), F(c, m_q16),
            F(c, i_q16), F(c, md_q16), F(c, r_q24), F(c, r_over_half_track_q24),
            F(c, tau_limit_q16), F(c, max_wheel_q16), F(c, cpr), F(c, dt), F(c, w)};
        const field_t sup[] = {
            F(s, lim), F(s, window2), F(s, window_us), F(s, top), F(s, start), F(s, shape_k),
            F(s, over), F(s, brake_k), F(s, stop_us)};
        printf("const fw_calibration_t fw_fixed_cal = {\n");
        fields(cal, (int)(sizeof cal / sizeof cal[0]));
        ARR("classical", c->classical, 4);
        printf("};\n\nconst fw_supervisor_t fw_fixed_sup = {\n");
        fields(sup, (int)(sizeof sup / sizeof sup[0]));
        printf("};\n");
    }
    free(data);
    return 0;
}
