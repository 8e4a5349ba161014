/* The .flut reader (firmware_py/lut.py: load_any for the versions the controller runs). */
#include "lut.h"

#include <string.h>

#include "fuzzy_rules.h"
#include "lut_table.h"

#define HEADER_SIZE 64u
#define CRC_SIZE 4u
#define INPUT_SIZE 16u
#define INPUT3_SIZE 48u
#define CALIB_SIZE 40u
#define TABLE_SIZE 24u
#define TABLE3_SIZE 48u
#define MAX_AXIS_POINTS 4096u

static const char GAIN_NAMES[4][8] = {"kx", "ky", "kth", "kd"};

uint32_t lut_crc32(const uint8_t *data, uint32_t len)
{
    uint32_t c = 0xFFFFFFFFu, i;
    int k;
    for (i = 0; i < len; i++) {
        c ^= data[i];
        for (k = 0; k < 8; k++)
            c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return c ^ 0xFFFFFFFFu;
}

/* version 1 after the calibration records: the surface tables */
static int load_surface(fw_artifact_t *art, const uint8_t *data, uint32_t off, uint32_t end,
                        uint32_t n_in, uint32_t n_out, uint32_t desc_off)
{
    uint32_t k, a, j, g;
    int found[4] = {0, 0, 0, 0};
    for (k = 0; k < n_out; k++) {
        const uint8_t *d = data + desc_off + k * TABLE_SIZE;
        uint32_t fb = d[8], n_axes = d[9];
        if (!lut_table_name_ok(d, 8))
            return TE_NAME;
        if (n_axes > 3 || fb > 16)
            return TE_TABLE_DESC;
        for (a = 0; a < n_axes; a++) {
            uint32_t c = rd_u16(d + 14 + 2 * a);
            if (d[10 + a] >= n_in)
                return TE_TABLE_DESC;
            for (j = 0; j < a; j++)
                if (d[10 + j] == d[10 + a])
                    return TE_TABLE_DESC;
            (void)c;
        }
        for (a = 0; a < n_axes; a++) {
            uint32_t c = rd_u16(d + 14 + 2 * a);
            if (c < 2 || c > MAX_AXIS_POINTS)
                return TE_TABLE_DESC;
        }
    }
    for (k = 0; k < n_out; k++) {
        const uint8_t *d = data + desc_off + k * TABLE_SIZE;
        fw_table_t t;
        uint32_t nv = 1, s = 1;
        memset(&t, 0, sizeof t);
        t.n_axes = d[9];
        t.shift = (uint8_t)(16u - d[8]);
        for (a = 0; a < t.n_axes; a++) {
            uint32_t c = rd_u16(d + 14 + 2 * a), i;
            t.axes[a] = d[10 + a];
            t.count[a] = (uint16_t)c;
            if (off + 4u * c > end)
                return TE_BREAKPOINTS;
            t.bp_off[a] = off;
            for (i = 1; i < c; i++)
                if (rd_i32(data + off + 4 * i) < rd_i32(data + off + 4 * (i - 1)))
                    return TE_BREAKPOINTS;
            if (rd_i32(data + off) == rd_i32(data + off + 4)
                || rd_i32(data + off + 4 * (c - 2)) == rd_i32(data + off + 4 * (c - 1)))
                return TE_BREAKPOINTS;
            for (i = 2; i < c; i++)
                if (rd_i32(data + off + 4 * (i - 2)) == rd_i32(data + off + 4 * (i - 1))
                    && rd_i32(data + off + 4 * (i - 1)) == rd_i32(data + off + 4 * i))
                    return TE_BREAKPOINTS;
            off += 4u * c;
            nv *= c;
        }
        if ((uint64_t)off + 2u * (uint64_t)nv > end)
            return TE_VALUES;
        t.val_off = off;
        off += 2u * nv;
        off += (4u - off % 4u) % 4u;
        for (j = 0; j < k; j++)
            if (memcmp(d, data + desc_off + j * TABLE_SIZE, 8) == 0)
                return TE_TABLE_TWICE;
        for (a = t.n_axes; a-- > 0;) {
            t.stride[a] = s;
            s *= t.count[a];
        }
        for (g = 0; g < 4; g++)
            if (memcmp(d, GAIN_NAMES[g], 8) == 0) {
                art->u.gain[g] = t;
                found[g] = 1;
            }
    }
    if (off != end)
        return TE_SIZE;
    for (g = 0; g < 4; g++)
        if (!found[g])
            return TE_NO_GAIN;
    art->kind = FW_KIND_SURFACE;
    return TE_NONE;
}

int lut_load_artifact(fw_artifact_t *art, const uint8_t *data, uint32_t len)
{
    uint32_t version, hsize, total, n_in, n_out, n_cal, in_frac, out_frac, flags, off, k, j;
    uint64_t need;
    int general;
    memset(art, 0, sizeof *art);
    art->data = data;
    art->len = len;
    if (data == 0 || len < HEADER_SIZE + CRC_SIZE)
        return TE_TRUNCATED;
    if (memcmp(data, "FLUT", 4) != 0)
        return TE_MAGIC;
    version = rd_u16(data + 4);
    hsize = rd_u16(data + 6);
    total = rd_u32(data + 8);
    n_in = data[12];
    n_out = data[13];
    n_cal = rd_u16(data + 14);
    in_frac = data[16];
    out_frac = data[17];
    flags = rd_u16(data + 18);
    if (version != 1 && version != 2 && version != 3)
        return TE_VERSION;
    general = version == 3;
    if (hsize != HEADER_SIZE)
        return TE_HEADER_SIZE;
    if (total != len)
        return TE_LENGTH;
    if (lut_crc32(data, total - CRC_SIZE) != rd_u32(data + total - CRC_SIZE))
        return TE_CRC;
    if (in_frac != 16 || out_frac != 16)
        return TE_QFORMAT;
    if (general)          /* firmware_py parses it, then refuses it: not the controller's */
        return TE_GENERAL;
    if (n_in != 3)
        return TE_IN_OUT;
    if (version == 2 && n_out != 4)
        return TE_IN_OUT;
    need = HEADER_SIZE + (uint64_t)n_in * INPUT_SIZE + (uint64_t)n_cal * CALIB_SIZE + CRC_SIZE;
    if (version != 2)
        need += (uint64_t)n_out * TABLE_SIZE;
    if (need > total)
        return TE_DIRECTORY;
    memcpy(art->spec_sha256, data + 20, 32);
    off = HEADER_SIZE;
    for (k = 0; k < n_in; k++) {
        if (!lut_table_name_ok(data + off, 8))
            return TE_NAME;
        art->mag[k] = (uint8_t)(data[off + 8] & 1u);
        off += INPUT_SIZE;
    }
    art->cal_off = off;
    art->n_cal = (uint16_t)n_cal;
    for (k = 0; k < n_cal; k++) {
        if (!lut_table_name_ok(data + off, 24))
            return TE_NAME;
        for (j = 0; j < k; j++)
            if (memcmp(data + off, data + art->cal_off + j * CALIB_SIZE, 24) == 0)
                return TE_CAL_TWICE;
        if (data[off + 24] > 62)
            return TE_CAL_FRAC;
        off += CALIB_SIZE;
    }
    if (version == 2)       /* the header's flags field is the kind there */
        return fuzzy_rules_load_body(art, data, off, total - CRC_SIZE, flags);
    if (!(FW_KINDS & FW_KINDS_SURFACE))
        return TE_CAPACITY;
    return load_surface(art, data, off + n_out * TABLE_SIZE, total - CRC_SIZE, n_in, n_out,
                        off);
}

void lut_gains(const fw_artifact_t *art, int64_t ex, int64_t ey, int64_t eth, int64_t g[4])
{
    int64_t x[3];
    int k;
    x[0] = art->mag[0] && ex < 0 ? -ex : ex;
    x[1] = art->mag[1] && ey < 0 ? -ey : ey;
    x[2] = art->mag[2] && eth < 0 ? -eth : eth;
    if (!(FW_KINDS & FW_KINDS_SURFACE) || art->kind != FW_KIND_SURFACE) {
        fuzzy_rules_gains(art, x, g);
        return;
    }
    for (k = 0; k < 4; k++)
        g[k] = lut_table_lookup(&art->u.gain[k], art->data, x);
}
