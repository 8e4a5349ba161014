/* The fast engine's loop: the in-process lockstep run of hil.run.inprocess.Lockstep (direct
 * link) in one C call, with the firmware the C core itself (firmware_c, linked in) and the
 * plant plant_sim's model written again in C.
 *
 * plant_sim (model.py, drive.py, sensors.py, node.py, wire.py) stays the reference: every
 * float operation below is the Python one in the same order (compiled with
 * -ffp-contract=off, no fast-math; cos/sin/tanh/exp/fmod/floor from the same libm CPython
 * calls), so the traces agree bit for bit; tests/test_engine_fast.py checks that on every
 * scenario. The Gaussian and uniform draws of the pose sensor are numpy's: the caller draws
 * them in advance, in the order plant_sim draws them, and hands them in.
 *
 * The link is hil.bus.link.DirectLink, the lockstep's: one FIFO per node, frames delivered to every other
 * node in send order, and the deliver loop's round (one frame to the firmware, one to the
 * plant, one to the harness) kept exactly, since the order decides each frame's time stamp.
 * The harness's inbox only matters for REF_ACK (the segment stream), so it is a count of
 * frames with the positions of the REF_ACKs in it. */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "fw_node.h"

#define ENG_QUEUE 1024            /* frames waiting in a node's inbox (a run needs < 16) */
#define ENG_HISTORY 4096          /* pose sensor latency + 1, in ticks */
#define ENG_JUMPS 16
#define ENG_SEGS 1024
#define HOST_FRAMES 32            /* fw_hal_host.c: FW_HOST_FRAMES */

/* run() results */
#define ENG_DONE 0
#define ENG_NOT_ARMED 1           /* the plant stayed IDLE: the firmware did not arm */
#define ENG_STEPS 2               /* more loop steps than max_steps */
#define ENG_FULL 3                /* a result buffer is full */
#define ENG_OVERFLOW 4            /* an inbox overflowed (never in a sane run) */

typedef struct {
    uint32_t count, lost, id[HOST_FRAMES];
    uint8_t len[HOST_FRAMES], data[HOST_FRAMES][8];
} host_frames_t;

typedef struct { uint8_t start, len; } field_t;

/* everything the plant and the loop are given (hil/engine/native.py fills it) */
typedef struct {
    double r, R, d, m, J;                      /* the plant's vehicle (with mismatch) */
    double limit, deadband, lag_gain;
    int32_t watchdog_periods, counts_per_rev, counter_bits, substeps;
    double dt;
    int64_t n_ticks;
    int32_t slip_on, disp_on;                  /* Noise: amplitude, period, start, end */
    double slip[4], disp[4];
    int32_t torque_on, friction_on;
    double torque[5];                          /* force, moment, force amp, moment amp, period */
    double friction[5];                        /* viscous v, w, coulomb v, w, eps */
    double start[7];
    int32_t pose_every, pose_latency, noise_xy_on, noise_th_on, outlier_on, n_jumps;
    double noise_xy, noise_th, outlier_p, outlier_mag;
    int64_t jump_tick[ENG_JUMPS], jump_r[ENG_JUMPS], jump_l[ENG_JUMPS];
    int32_t drop_on;
    int64_t drop_tick;
    double drop_limit;
    double timeout_s;                          /* the plant's lockstep timeout */
    double status_period_s;
    int32_t status_every_ticks, rx_max_delta;
    /* frame ids and signal layouts (from the DBC, by the caller) */
    uint32_t id_wheel_enc, id_pose_fix, id_plant_status, id_torque, id_fw_status, id_ref_ack;
    uint8_t len_torque, len_fw_status;
    field_t we_cnt, we_flags, we_r, we_l, pf_cnt, pf_x, pf_y, pf_th;
    field_t ps_cnt, ps_state, ps_wdog, ps_tick, tq_cnt, tq_echo, tq_r, tq_l, fs_state;
    field_t ack_next, ack_free;
    int32_t plant_idle, plant_running, plant_finished, fw_armed;
    int64_t max_steps;
    /* tests only, -1 otherwise: from this plant tick on the firmware's TORQUE_CMDs are lost
     * before the bus (a firmware that does not answer: the plant's timeout path) */
    int64_t mute_torque_from;
} eng_params_t;

typedef struct { uint32_t id; uint8_t len; uint8_t data[8]; } frame_t;
typedef struct { frame_t f[ENG_QUEUE]; uint32_t head, n; } queue_t;

typedef struct {
    eng_params_t p;
    fw_node_t *fw;
    host_frames_t *out;
    /* noise draws, consumed in order */
    const double *normals, *uniforms;
    int64_t n_normals, n_uniforms, i_normal, i_uniform;
    /* plant state */
    double s[7];
    int64_t tick, missed;
    double limit, cmd[2], st[2];
    int32_t missing, tripped, trips, trip_flag, limited, derated;
    int64_t limited_ticks;
    double hist[ENG_HISTORY][3];
    int32_t hist_head, hist_n;
    int64_t outliers;
    uint32_t cnt_we, cnt_pf, cnt_ps;
    int32_t rx_last;                            /* -1: none yet */
    int64_t bad_length, bad_crc, bad_counter;
    /* plant node */
    int32_t state, done;
    double next_status, tick_sent_at;
    int64_t misses, stale;
    /* link */
    queue_t q_fw, q_plant;
    uint64_t hil_pushed, hil_popped;
    uint64_t *ack_pos;                          /* the caller's: the harness's inbox falls */
    uint8_t *ack_data;                          /* behind the run (one frame a round), */
    int64_t ack_cap, ack_head, ack_n;           /* as the reference's deque does */
    /* harness: the segment stream */
    int32_t streaming, in_flight, free_slots, next_seg, n_segs;
    uint8_t seg_data[ENG_SEGS][2][8];
    uint32_t seg_id[2];
    uint8_t seg_len[2];
    /* loop */
    double poll_t;
    int64_t steps;
    int32_t phase, deliver_active, moved, error;
    /* results */
    double *plant_rows;                         /* 14 per tick, TickRecord.COLUMNS */
    int64_t *fw_rows;                           /* FW_TRACE_COLUMNS per row */
    uint8_t *torque;                            /* 8 per TORQUE_CMD (len_torque used) */
    int64_t cap_plant, cap_fw, cap_torque, n_plant, n_fw, n_torque;
} eng_t;

size_t eng_sizeof(void);
size_t eng_sizeof(void) { return sizeof(eng_t); }

/* ------------------------------------------------------------ wire (plant_sim/wire.py) */

static uint8_t crc_table[256];

static void crc_init(void)
{
    for (int b = 0; b < 256; b++) {
        uint8_t c = (uint8_t)b;
        for (int i = 0; i < 8; i++)
            c = (uint8_t)((c & 0x80) ? ((c << 1) ^ 0x1D) : (c << 1));
        crc_table[b] = c;
    }
}

static uint8_t frame_crc(uint32_t id, const uint8_t *data, uint8_t len)
{
    uint8_t c = 0xFF;
    c = crc_table[c ^ (id & 0xFF)];
    c = crc_table[c ^ ((id >> 8) & 0xFF)];
    for (uint8_t i = 1; i < len; i++)
        c = crc_table[c ^ data[i]];
    return (uint8_t)(c ^ 0xFF);
}

static uint64_t put(uint64_t word, field_t f, int64_t v)
{
    uint64_t mask = f.len >= 64 ? ~0ull : ((1ull << f.len) - 1);
    return word | (((uint64_t)v & mask) << f.start);
}

static int64_t get(uint64_t word, field_t f, int is_signed)
{
    uint64_t mask = (1ull << f.len) - 1;
    uint64_t v = (word >> f.start) & mask;
    if (is_signed && (v >> (f.len - 1)))
        return (int64_t)v - (int64_t)(1ull << f.len);
    return (int64_t)v;
}

static uint64_t word_of(const uint8_t *d, uint8_t len)
{
    uint64_t w = 0;
    for (int i = len - 1; i >= 0; i--)
        w = (w << 8) | d[i];
    return w;
}

static void seal(uint32_t id, uint64_t word, uint8_t len, frame_t *f)
{
    f->id = id;
    f->len = len;
    for (int i = 0; i < len; i++)
        f->data[i] = (uint8_t)(word >> (8 * i));
    f->data[0] = frame_crc(id, f->data, len);
}

/* ------------------------------------------------------------ the link */

static void q_push(eng_t *e, queue_t *q, const frame_t *f)
{
    if (q->n >= ENG_QUEUE) {
        e->error = ENG_OVERFLOW;
        return;
    }
    q->f[(q->head + q->n) % ENG_QUEUE] = *f;
    q->n++;
}

static int q_pop(queue_t *q, frame_t *f)
{
    if (q->n == 0)
        return 0;
    *f = q->f[q->head];
    q->head = (q->head + 1) % ENG_QUEUE;
    q->n--;
    return 1;
}

static void hil_push(eng_t *e, const frame_t *f)
{
    if (f->id == e->p.id_ref_ack) {
        if (e->ack_n >= e->ack_cap) {
            e->error = ENG_FULL;
        } else {
            int64_t k = (e->ack_head + e->ack_n) % e->ack_cap;
            e->ack_pos[k] = e->hil_pushed;
            memcpy(e->ack_data + 8 * k, f->data, 8);
            e->ack_n++;
        }
    }
    e->hil_pushed++;
}

/* a frame from the plant: to the firmware and the harness (the recorder drops it) */
static void from_plant(eng_t *e, const frame_t *f)
{
    q_push(e, &e->q_fw, f);
    hil_push(e, f);
}

static void from_fw(eng_t *e, const frame_t *f)
{
    if (f->id == e->p.id_torque && f->len == e->p.len_torque) {
        if (e->n_torque >= e->cap_torque)
            e->error = ENG_FULL;
        else
            memcpy(e->torque + 8 * e->n_torque++, f->data, 8);
    }
    q_push(e, &e->q_plant, f);
    hil_push(e, f);
}

static void from_harness(eng_t *e, const frame_t *f)
{
    q_push(e, &e->q_fw, f);
    q_push(e, &e->q_plant, f);
}

static void fw_out(eng_t *e)
{
    host_frames_t *o = e->out;
    for (uint32_t i = 0; i < o->count; i++) {
        frame_t f;
        f.id = o->id[i];
        f.len = o->len[i];
        memset(f.data, 0, 8);
        memcpy(f.data, o->data[i], f.len);
        if (f.id == e->p.id_torque && e->p.mute_torque_from >= 0
            && e->tick >= e->p.mute_torque_from)
            continue;
        from_fw(e, &f);
    }
    if (o->lost)
        e->error = ENG_OVERFLOW;
    o->count = 0;
    o->lost = 0;
}

/* ------------------------------------------------------------ plant model (model.py) */

static double noise_value(const double *n, double t)
{
    /* Noise.value: Python's float % (the result takes the divisor's sign) */
    if (t < n[2] || t >= n[3])
        return 0.0;
    double a = (t - n[2]) / n[1];
    double ph = fmod(a, 1.0);
    if (ph != 0.0) {
        if (ph < 0.0)
            ph += 1.0;
    } else {
        ph = copysign(0.0, 1.0);
    }
    double tri;
    if (ph < 0.25)
        tri = 4.0 * ph;
    else if (ph < 0.75)
        tri = 2.0 - 4.0 * ph;
    else
        tri = 4.0 * ph - 4.0;
    return n[0] * tri;
}

static double slip_vx(const eng_t *e, double t) { return e->p.slip_on ? noise_value(e->p.slip, t) : 0.0; }
static double disp_x(const eng_t *e, double t) { return e->p.disp_on ? noise_value(e->p.disp, t) : 0.0; }

static void deriv(const eng_t *e, double t, const double *s, double tau_r, double tau_l,
                  double *ds)
{
    const eng_params_t *p = &e->p;
    double th = s[2], v = s[3], w = s[4];
    double r = p->r, R = p->R, d = p->d, m = p->m, J = p->J;
    double fv = 0.0, fw = 0.0;
    if (p->friction_on) {
        double eps = p->friction[4];
        fv = p->friction[0] * v + p->friction[2] * tanh(v / eps);
        fw = p->friction[1] * w + p->friction[3] * tanh(w / eps);
    }
    if (p->torque_on) {
        double sn = sin(2 * M_PI * t / p->torque[4]);
        double dv = p->torque[0] + p->torque[2] * sn;
        double dw = p->torque[1] + p->torque[3] * sn;
        fv += dv;
        fw += dw;
    }
    ds[0] = v * cos(th) + slip_vx(e, t);
    ds[1] = v * sin(th);
    ds[2] = w;
    ds[3] = (tau_r + tau_l) / (r * m) + d * w * w - fv / m;
    ds[4] = (R * (tau_r - tau_l) / r - m * d * w * v - fw) / J;
    ds[5] = (v + R * w) / r;
    ds[6] = (v - R * w) / r;
}

static void rk4_general(const eng_t *e, double t, double *s, double h, int n, double tr, double tl)
{
    double k1[7], k2[7], k3[7], k4[7], a[7];
    for (int it = 0; it < n; it++) {
        deriv(e, t, s, tr, tl, k1);
        for (int i = 0; i < 7; i++) a[i] = s[i] + h / 2 * k1[i];
        deriv(e, t + h / 2, a, tr, tl, k2);
        for (int i = 0; i < 7; i++) a[i] = s[i] + h / 2 * k2[i];
        deriv(e, t + h / 2, a, tr, tl, k3);
        for (int i = 0; i < 7; i++) a[i] = s[i] + h * k3[i];
        deriv(e, t + h, a, tr, tl, k4);
        for (int i = 0; i < 7; i++)
            s[i] = s[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]);
        t += h;
    }
}

static void rk4_plain(const eng_t *e, double t, double *s, double h, int n, double tau_r,
                      double tau_l)
{
    const eng_params_t *p = &e->p;
    double r = p->r, R = p->R, d = p->d, m = p->m, J = p->J;
    double acc = (tau_r + tau_l) / (r * m);
    double rot = R * (tau_r - tau_l) / (r * J);
    double mdJ = m * d / J;
    double h2 = h / 2, h6 = h / 6;
    int slip = p->slip_on;
    double x = s[0], y = s[1], th = s[2], v = s[3], w = s[4], pr = s[5], pl = s[6];
    double s_a = slip ? noise_value(p->slip, t) : 0.0;
    for (int it = 0; it < n; it++) {
        double dx1 = v * cos(th), dy1 = v * sin(th), dv1 = acc + d * w * w, dw1 = rot - mdJ * w * v;
        double th2 = th + h2 * w, v2 = v + h2 * dv1, w2 = w + h2 * dw1;
        double dx2 = v2 * cos(th2), dy2 = v2 * sin(th2), dv2 = acc + d * w2 * w2, dw2 = rot - mdJ * w2 * v2;
        double th3 = th + h2 * w2, v3 = v + h2 * dv2, w3 = w + h2 * dw2;
        double dx3 = v3 * cos(th3), dy3 = v3 * sin(th3), dv3 = acc + d * w3 * w3, dw3 = rot - mdJ * w3 * v3;
        double th4 = th + h * w3, v4 = v + h * dv3, w4 = w + h * dw3;
        double dx4 = v4 * cos(th4), dy4 = v4 * sin(th4), dv4 = acc + d * w4 * w4, dw4 = rot - mdJ * w4 * v4;
        double vs = v + 2.0 * v2 + 2.0 * v3 + v4;
        double ws = w + 2.0 * w2 + 2.0 * w3 + w4;
        x += h6 * (dx1 + 2.0 * dx2 + 2.0 * dx3 + dx4);
        if (slip) {
            double t_end = t + h;
            double s_b = noise_value(p->slip, t_end);
            x += h6 * (s_a + 4.0 * noise_value(p->slip, t + h2) + s_b);
            t = t_end;
            s_a = s_b;
        }
        y += h6 * (dy1 + 2.0 * dy2 + 2.0 * dy3 + dy4);
        th += h6 * ws;
        pr += h6 * (vs + R * ws) / r;
        pl += h6 * (vs - R * ws) / r;
        v += h6 * (dv1 + 2.0 * dv2 + 2.0 * dv3 + dv4);
        w += h6 * (dw1 + 2.0 * dw2 + 2.0 * dw3 + dw4);
    }
    s[0] = x; s[1] = y; s[2] = th; s[3] = v; s[4] = w; s[5] = pr; s[6] = pl;
}

static double wrap_angle(double a)
{
    a = fmod(a + M_PI, 2 * M_PI);
    if (a <= 0)
        a += 2 * M_PI;
    return a - M_PI;
}

static double plant_t(const eng_t *e) { return (double)e->tick * e->p.dt; }

static void pose(const eng_t *e, double *out)
{
    out[0] = e->s[0] + disp_x(e, plant_t(e));
    out[1] = e->s[1];
    out[2] = e->s[2];
}

static void hist_record(eng_t *e)
{
    int32_t cap = e->p.pose_latency + 1;
    double ps[3];
    pose(e, ps);
    if (e->hist_n == cap) {
        e->hist_head = (e->hist_head + 1) % cap;
        e->hist_n--;
    }
    int32_t k = (e->hist_head + e->hist_n) % cap;
    memcpy(e->hist[k], ps, sizeof ps);
    e->hist_n++;
}

/* drive.py */
static double clampd(const eng_t *e, double t)
{
    if (!isfinite(t))
        return 0.0;
    double lim = e->limit;
    return t < -lim ? -lim : t > lim ? lim : t;
}

static void drive_update(eng_t *e, int got, double cr_in, double cl_in, double *out)
{
    if (got) {
        double cr = clampd(e, cr_in), cl = clampd(e, cl_in);
        e->limited = cr != cr_in || cl != cl_in;
        e->cmd[0] = cr;
        e->cmd[1] = cl;
        e->missing = 0;
        e->tripped = 0;
    } else {
        e->missing++;
        if (!e->tripped && e->missing >= e->p.watchdog_periods) {
            e->tripped = 1;
            e->trips++;
            e->trip_flag = 1;
        }
        if (e->tripped) {
            e->cmd[0] = 0.0;
            e->cmd[1] = 0.0;
        } else if (e->derated) {
            double h0 = e->cmd[0], h1 = e->cmd[1];
            e->cmd[0] = clampd(e, h0);
            e->cmd[1] = clampd(e, h1);
            e->limited = e->limited || e->cmd[0] != h0 || e->cmd[1] != h1;
        }
    }
    double g = e->p.lag_gain, sr, sl;
    if (g == 1.0) {
        sr = e->cmd[0];
        sl = e->cmd[1];
    } else {
        sr = e->st[0];
        sl = e->st[1];
        sr += g * (e->cmd[0] - sr);
        sl += g * (e->cmd[1] - sl);
    }
    if (e->derated) {
        double o0 = clampd(e, sr), o1 = clampd(e, sl);
        int hit = o0 != sr || o1 != sl || e->limited;
        e->limited = hit;
        e->limited_ticks += hit;
        sr = o0;
        sl = o1;
    }
    e->st[0] = sr;
    e->st[1] = sl;
    double db = e->p.deadband;
    out[0] = fabs(sr) < db ? 0.0 : sr;
    out[1] = fabs(sl) < db ? 0.0 : sl;
}

static int take_flags(eng_t *e)
{
    int flags = ((e->trip_flag || e->tripped) ? 1 : 0) | (e->limited ? 2 : 0);
    e->trip_flag = 0;
    return flags;
}

static int64_t pymod(int64_t a, int64_t m)
{
    int64_t r = a % m;
    return r < 0 ? r + m : r;
}

static int64_t encoder_count(const eng_t *e, double phi)
{
    double c = floor(phi / (2 * M_PI) * (double)e->p.counts_per_rev);
    return pymod((int64_t)c, (int64_t)1 << e->p.counter_bits);
}

static void plant_step(eng_t *e, int got, double tr_cmd, double tl_cmd, int missed)
{
    const eng_params_t *p = &e->p;
    if (p->drop_on && e->tick >= p->drop_tick && !e->derated) {
        e->limit = e->limit < p->drop_limit ? e->limit : p->drop_limit;
        e->derated = 1;
    }
    double tau[2];
    drive_update(e, got, tr_cmd, tl_cmd, tau);
    e->missed += missed;
    double t0 = plant_t(e);
    double ps[3];
    pose(e, ps);
    if (e->n_plant < e->cap_plant) {
        double *row = e->plant_rows + 14 * e->n_plant++;
        row[0] = (double)e->tick; row[1] = t0; row[2] = ps[0]; row[3] = ps[1];
        row[4] = wrap_angle(ps[2]); row[5] = e->s[3]; row[6] = e->s[4];
        row[7] = got ? tr_cmd : NAN; row[8] = got ? tl_cmd : NAN;
        row[9] = tau[0]; row[10] = tau[1]; row[11] = slip_vx(e, t0); row[12] = disp_x(e, t0);
        row[13] = missed;
    } else {
        e->error = ENG_FULL;
    }
    double h = p->dt / (double)p->substeps;
    if (p->torque_on || p->friction_on)
        rk4_general(e, t0, e->s, h, p->substeps, tau[0], tau[1]);
    else
        rk4_plain(e, t0, e->s, h, p->substeps, tau[0], tau[1]);
    e->tick++;
    hist_record(e);
}

static double normal(eng_t *e)
{
    return e->i_normal < e->n_normals ? e->normals[e->i_normal++] : (e->error = ENG_FULL, 0.0);
}

static double uniform(eng_t *e)
{
    return e->i_uniform < e->n_uniforms ? e->uniforms[e->i_uniform++] : (e->error = ENG_FULL, 0.0);
}

/* sensors.py: the fix due at this tick; 0 if none */
static int pose_fix(eng_t *e, int64_t *q)
{
    const eng_params_t *p = &e->p;
    if (p->pose_every <= 0 || e->tick % p->pose_every != 0)
        return 0;
    double x = e->hist[e->hist_head][0], y = e->hist[e->hist_head][1], th = e->hist[e->hist_head][2];
    if (p->noise_xy_on) {
        x += p->noise_xy * normal(e);
        y += p->noise_xy * normal(e);
    }
    if (p->noise_th_on)
        th += p->noise_th * normal(e);
    if (p->outlier_on) {
        double u = uniform(e), sx = uniform(e), sy = uniform(e);
        if (u < p->outlier_p) {
            double mg = p->outlier_mag;
            x += sx < 0.5 ? mg : -mg;
            y += sy < 0.5 ? mg : -mg;
            e->outliers++;
        }
    }
    const double xy_lsb = 1.0 / 4096, th_lsb = 2 * M_PI / 4096;
    int64_t qx = (int64_t)rint(x / xy_lsb), qy = (int64_t)rint(y / xy_lsb);
    int64_t lo = -(1 << 19), hi = (1 << 19) - 1;
    qx = qx < lo ? lo : qx > hi ? hi : qx;
    qy = qy < lo ? lo : qy > hi ? hi : qy;
    int64_t qt = (int64_t)rint(th / th_lsb);
    qt = pymod(qt + 2048, 4096) - 2048;
    q[0] = qx; q[1] = qy; q[2] = qt;
    return 1;
}

/* ------------------------------------------------------------ plant node (node.py) */

static void plant_status(eng_t *e, frame_t *f)
{
    const eng_params_t *p = &e->p;
    uint64_t w = 0;
    w = put(w, p->ps_cnt, e->cnt_ps);
    e->cnt_ps = (e->cnt_ps + 1) & 0xF;
    w = put(w, p->ps_state, e->state);
    w = put(w, p->ps_wdog, e->trips < 0xFFFF ? e->trips : 0xFFFF);
    w = put(w, p->ps_tick, e->tick & 0xFFFFFFFF);
    seal(p->id_plant_status, w, 8, f);
}

static void tick_frames(eng_t *e, double now)
{
    const eng_params_t *p = &e->p;
    frame_t f;
    int64_t q[3];
    if (pose_fix(e, q)) {
        uint64_t w = put(0, p->pf_cnt, e->cnt_pf);
        e->cnt_pf = (e->cnt_pf + 1) & 0xF;
        w = put(w, p->pf_x, q[0]);
        w = put(w, p->pf_y, q[1]);
        w = put(w, p->pf_th, q[2]);
        seal(p->id_pose_fix, w, 8, &f);
        from_plant(e, &f);
    }
    int64_t enc_r = encoder_count(e, e->s[5]), enc_l = encoder_count(e, e->s[6]);
    if (p->n_jumps) {
        int64_t mod = (int64_t)1 << p->counter_bits, sr = 0, sl = 0;
        for (int i = 0; i < p->n_jumps; i++)
            if (e->tick >= p->jump_tick[i]) {
                sr += p->jump_r[i];
                sl += p->jump_l[i];
            }
        enc_r = pymod(enc_r + sr, mod);
        enc_l = pymod(enc_l + sl, mod);
    }
    uint64_t w = put(0, p->we_cnt, e->cnt_we);
    e->cnt_we = (e->cnt_we + 1) & 0xF;
    w = put(w, p->we_flags, take_flags(e));
    w = put(w, p->we_r, enc_r);
    w = put(w, p->we_l, enc_l);
    seal(p->id_wheel_enc, w, 8, &f);
    from_plant(e, &f);
    e->tick_sent_at = now;
    if (e->tick % p->status_every_ticks == 0 && e->tick) {
        plant_status(e, &f);
        from_plant(e, &f);
    }
}

static void advance(eng_t *e, int got, double tr, double tl, int missed, double now)
{
    plant_step(e, got, tr, tl, missed);
    if (e->tick >= e->p.n_ticks) {
        frame_t f;
        e->state = e->p.plant_finished;
        e->done = 1;
        e->next_status = now + e->p.status_period_s;
        plant_status(e, &f);
        from_plant(e, &f);
        return;
    }
    tick_frames(e, now);
}

static void plant_handle(eng_t *e, const frame_t *f, double now)
{
    const eng_params_t *p = &e->p;
    if (f->id == p->id_fw_status && e->state == p->plant_idle) {
        if (f->len == p->len_fw_status && f->data[0] == frame_crc(f->id, f->data, f->len)
            && get(word_of(f->data, f->len), p->fs_state, 0) == p->fw_armed) {
            frame_t st;
            e->state = p->plant_running;
            plant_status(e, &st);
            from_plant(e, &st);
            tick_frames(e, now);
        }
        return;
    }
    if (f->id != p->id_torque || e->state != p->plant_running)
        return;
    if (f->len != p->len_torque) {
        e->bad_length++;
        return;
    }
    if (f->data[0] != frame_crc(f->id, f->data, f->len)) {
        e->bad_crc++;
        return;
    }
    uint64_t w = word_of(f->data, f->len);
    int32_t cnt = (int32_t)(f->data[1] & 0xF);
    if (e->rx_last >= 0) {
        int32_t delta = (cnt - e->rx_last) & 0xF;
        if (delta == 0 || delta > p->rx_max_delta) {
            e->rx_last = cnt;
            e->bad_counter++;
            return;
        }
    }
    e->rx_last = cnt;
    int64_t echo = get(w, p->tq_echo, 0);
    double tr = (double)get(w, p->tq_r, 1) * 0.001, tl = (double)get(w, p->tq_l, 1) * 0.001;
    if (echo != (e->tick & 0xF)) {
        e->stale++;
        return;
    }
    advance(e, 1, tr, tl, 0, now);
}

static void plant_poll(eng_t *e, double now)
{
    if (e->state != e->p.plant_running) {
        if (now >= e->next_status && e->state == e->p.plant_idle) {
            frame_t f;
            e->next_status = now + e->p.status_period_s;
            plant_status(e, &f);
            from_plant(e, &f);
        }
        return;
    }
    if (now - e->tick_sent_at >= e->p.timeout_s) {
        e->misses++;
        advance(e, 0, 0.0, 0.0, 1, now);
    }
}

/* ------------------------------------------------------------ harness (inprocess.py) */

static void harness_rx(eng_t *e, const uint8_t *data)
{
    const eng_params_t *p = &e->p;
    if (!e->streaming)
        return;
    uint64_t w = word_of(data, 4);
    e->free_slots = (int32_t)get(w, p->ack_free, 0);
    if (e->in_flight && get(w, p->ack_next, 0) == (e->next_seg & 0xF))
        e->in_flight = 0;
    if (!e->in_flight && e->free_slots > 0 && e->next_seg < e->n_segs) {
        e->in_flight = 1;
        for (int k = 0; k < 2; k++) {
            frame_t f;
            f.id = e->seg_id[k];
            f.len = e->seg_len[k];
            memcpy(f.data, e->seg_data[e->next_seg][k], 8);
            from_harness(e, &f);
        }
        e->next_seg++;
    }
}

static double now_s(const eng_t *e) { return plant_t(e); }

static uint64_t now_us(const eng_t *e) { return (uint64_t)(int64_t)rint(now_s(e) * 1e6); }

/* one round of Lockstep._deliver_all: 1 if anything moved */
static int deliver_round(eng_t *e)
{
    int progressed = 0;
    frame_t f;
    if (q_pop(&e->q_fw, &f)) {
        progressed = 1;
        fw_node_on_frame(e->fw, f.id, f.data, f.len, now_us(e));
        fw_out(e);
        int64_t row[FW_TRACE_COLUMNS];
        if (fw_node_trace_row(e->fw, row)) {
            if (e->n_fw < e->cap_fw)
                memcpy(e->fw_rows + FW_TRACE_COLUMNS * e->n_fw++, row, sizeof row);
            else
                e->error = ENG_FULL;
        }
    }
    if (q_pop(&e->q_plant, &f)) {
        progressed = 1;
        plant_handle(e, &f, now_s(e));
    }
    if (e->hil_popped < e->hil_pushed) {
        progressed = 1;
        if (e->ack_n && e->ack_pos[e->ack_head] == e->hil_popped) {
            uint8_t d[8];
            memcpy(d, e->ack_data + 8 * e->ack_head, 8);
            e->ack_head = (e->ack_head + 1) % e->ack_cap;
            e->ack_n--;
            e->hil_popped++;
            harness_rx(e, d);
        } else {
            e->hil_popped++;
        }
    }
    return progressed;
}

static int deliver_all(eng_t *e)
{
    int moved = 0;
    while (deliver_round(e) && !e->error)
        moved = 1;
    return moved;
}

/* ------------------------------------------------------------ the API */

int eng_init(eng_t *e, const eng_params_t *p, fw_node_t *fw, host_frames_t *out,
             const double *normals, int64_t n_normals, const double *uniforms,
             int64_t n_uniforms);
int eng_init(eng_t *e, const eng_params_t *p, fw_node_t *fw, host_frames_t *out,
             const double *normals, int64_t n_normals, const double *uniforms,
             int64_t n_uniforms)
{
    memset(e, 0, sizeof *e);
    crc_init();
    if (p->pose_latency + 1 > ENG_HISTORY || p->n_jumps > ENG_JUMPS || p->n_jumps < 0)
        return -1;
    e->p = *p;
    e->fw = fw;
    e->out = out;
    e->normals = normals;
    e->n_normals = n_normals;
    e->uniforms = uniforms;
    e->n_uniforms = n_uniforms;
    memcpy(e->s, p->start, sizeof e->s);
    e->limit = p->limit;
    e->rx_last = -1;
    e->state = p->plant_idle;
    /* PoseSensorModel starts its history with the start pose, then Plant records it */
    double ps[3];
    pose(e, ps);
    memcpy(e->hist[0], ps, sizeof ps);
    e->hist_n = 1;
    hist_record(e);
    return 0;
}

int eng_set_segment(eng_t *e, int32_t k, uint32_t id_a, const uint8_t *a, uint8_t len_a,
                    uint32_t id_b, const uint8_t *b, uint8_t len_b);
int eng_set_segment(eng_t *e, int32_t k, uint32_t id_a, const uint8_t *a, uint8_t len_a,
                    uint32_t id_b, const uint8_t *b, uint8_t len_b)
{
    if (k < 0 || k >= ENG_SEGS || len_a > 8 || len_b > 8)
        return -1;
    e->seg_id[0] = id_a;
    e->seg_id[1] = id_b;
    e->seg_len[0] = len_a;
    e->seg_len[1] = len_b;
    memset(e->seg_data[k], 0, sizeof e->seg_data[k]);
    memcpy(e->seg_data[k][0], a, len_a);
    memcpy(e->seg_data[k][1], b, len_b);
    if (k + 1 > e->n_segs)
        e->n_segs = k + 1;
    return 0;
}

void eng_buffers(eng_t *e, double *plant_rows, int64_t cap_plant, int64_t *fw_rows,
                 int64_t cap_fw, uint8_t *torque, int64_t cap_torque, uint64_t *ack_pos,
                 uint8_t *ack_data, int64_t ack_cap);
void eng_buffers(eng_t *e, double *plant_rows, int64_t cap_plant, int64_t *fw_rows,
                 int64_t cap_fw, uint8_t *torque, int64_t cap_torque, uint64_t *ack_pos,
                 uint8_t *ack_data, int64_t ack_cap)
{
    e->ack_pos = ack_pos;
    e->ack_data = ack_data;
    e->ack_cap = ack_cap;
    e->plant_rows = plant_rows;
    e->cap_plant = cap_plant;
    e->fw_rows = fw_rows;
    e->cap_fw = cap_fw;
    e->torque = torque;
    e->cap_torque = cap_torque;
}

/* Lockstep.run() from its start to the harness's DISARM: the error code. hf: the
 * harness's own frames, RESET_REF, REF_ORIGIN, ARM, DISARM (encoded by hil.bus.wire). */
int eng_run(eng_t *e, const frame_t *hf);
int eng_run(eng_t *e, const frame_t *hf)
{
    frame_t f;
    /* plant.start(0.0), fw.on_timer(0) */
    e->next_status = 0.0 + e->p.status_period_s;
    plant_status(e, &f);
    from_plant(e, &f);
    e->out->count = 0;
    fw_node_on_timer(e->fw, 0);
    fw_out(e);
    deliver_all(e);
    e->streaming = 1;
    from_harness(e, &hf[0]);
    from_harness(e, &hf[1]);
    deliver_all(e);
    from_harness(e, &hf[2]);
    while (!e->done && !e->error) {
        if (!deliver_all(e)) {
            if (e->error)
                break;
            double t = now_s(e);
            /* the plant's own clock for its timeout (Lockstep._poll_t) */
            e->poll_t = (e->poll_t > t ? e->poll_t : t) + e->p.timeout_s;
            plant_poll(e, e->poll_t);
            fw_node_on_timer(e->fw, now_us(e));
            fw_out(e);
            if (!deliver_all(e) && !e->error && e->state == e->p.plant_idle)
                return ENG_NOT_ARMED;
        }
        e->steps++;
        if (e->steps > e->p.max_steps)
            return ENG_STEPS;
    }
    if (e->error)
        return e->error;
    from_harness(e, &hf[3]);
    deliver_all(e);
    return e->error;
}

/* counts for the run's summary, in this order */
void eng_counts(const eng_t *e, int64_t *out);
void eng_counts(const eng_t *e, int64_t *out)
{
    out[0] = e->tick; out[1] = e->misses; out[2] = e->trips; out[3] = e->stale;
    out[4] = e->bad_length; out[5] = e->bad_crc; out[6] = e->bad_counter;
    out[7] = e->outliers; out[8] = e->limited_ticks; out[9] = e->n_plant; out[10] = e->n_fw;
    out[11] = e->n_torque; out[12] = e->state; out[13] = e->i_normal; out[14] = e->i_uniform;
}
