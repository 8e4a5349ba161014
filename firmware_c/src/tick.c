/* The control tick (firmware_py/tick.py), the same products in the same order. */
#include "tick.h"

#include <string.h>

#include "fx.h"
#include "laws.h"
#include "lut.h"
#include "output.h"
#include "pose.h"
#include "reference.h"
#include "stop.h"
#include "supervision.h"

void tick_control_tick(fw_node_t *n, uint8_t echo, int32_t enc_r, int32_t enc_l,
                       int64_t periods)
{
    const fw_calibration_t *c = FW_CAL(n);
    const fw_supervisor_t *sup = FW_SUP(n);
    fw_pose_t *p = &n->pose;
    fw_reference_t *ref = &n->ref;
    int first = n->run_tick == 0, o1, o2, o3, o4;
    uint32_t queued = ref->q_len;
    int64_t dr, dl, s1, d1, sum_s, sum_d, v, w, vr, wr, x, y, th, ex, ey, eth, eth_bam, g[4];
    int64_t vc, wc, uv, uw, tau_r, tau_l, lim = c->tau_limit_q16;
    int32_t fault = FW_FAULT_NONE;
    n->run_tick++;
    n->ticks++;
    if (first) {
        pose_start(p, enc_r, enc_l);
        reference_start(ref);
        dr = dl = 0;
    } else {
        if (!pose_encoder_step(p, enc_r, enc_l, c,
                               (int64_t)FW_CONFIG(n)->max_counts_per_tick * periods, &dr, &dl)) {
            stop_fault_tick(n, echo, FW_FAULT_ENCODER_JUMP);
            return;
        }
        n->run_period += periods;
        if (!reference_advance(ref, c->period_us * periods, FW_CONFIG(n)->ref_end)) {
            stop_fault_tick(n, echo, FW_FAULT_REF_UNDERRUN);
            return;
        }
        if (ref->seg_t >= ref->seg[0])
            reference_skip_finished(ref);
    }

    /* measured speeds: the mean over the speed window */
    s1 = dr + dl;
    d1 = dr - dl;
    pose_add_to_window(p, s1, d1, periods, FW_CONFIG(n)->speed_window);
    sum_s = p->sum_s;
    sum_d = p->sum_d;
    v = fx_mulsr(sum_s, c->kv, 32);
    w = fx_mulsr(sum_d, c->kw, 32);
    if (s1 || d1)
        pose_odometry(p, s1, d1, c->th48_per_count, c->m_per_count_q48);
    if (p->have_pend)
        pose_apply_pending(p);
    reference_velocities(ref, &vr, &wr);

    /* body-frame error e = R(theta)^T (q_r - q), e_theta wrapped to (-pi, pi] */
    x = p->x;
    y = p->y;
    th = p->th;
    o1 = laws_body_error(fx_asr(ref->xr - x + (1 << 15), 16), fx_asr(ref->yr - y + (1 << 15), 16),
                         (uint32_t)(th >> 16), &ex, &ey);
    eth_bam = fx_and(ref->thr - th, FX_MASK48) >> 16;
    eth = fx_bam_to_rad_q16((uint32_t)eth_bam);

    if (n->mode == FW_MODE_FUZZY)
        lut_gains(FW_ART(n), ex >= 0 ? ex : -ex, ey >= 0 ? ey : -ey, eth, g);
    else
        memcpy(g, c->classical, sizeof g);

    o2 = laws_kinematic(ex, ey, (uint32_t)eth_bam, vr, wr, g[0], g[1], g[2], &vc, &wc);
    if (first) {                  /* no previous v_c: no feed-forward on tick 0 */
        n->vc_prev = vc;
        n->wc_prev = wc;
    }
    o3 = laws_acceleration(vc, wc, n->vc_prev, n->wc_prev, v, w, g[3],
                           periods == 1 ? c->rate_q16 : c->rate_q16 / periods, &uv, &uw);
    n->vc_prev = vc;
    n->wc_prev = wc;
    o4 = laws_computed_torque(uv, uw, v, w, c->m_q16, c->i_q16, c->md_q16, c->r_q24,
                              c->r_over_half_track_q24, &tau_r, &tau_l);
    tau_r = fx_clamp(tau_r, -lim, lim);
    tau_l = fx_clamp(tau_l, -lim, lim);

    /* supervision (docs/safety.md): the wheel-speed limit, the following-error window */
    if (sup->top) {
        int64_t sr = sum_s + sum_d, sl = sum_s - sum_d;
        if (sr > sup->over || -sr > sup->over || sl > sup->over || -sl > sup->over)
            fault = FW_FAULT_OVERSPEED;
        tau_r = supervision_shape_torque(tau_r, sr, sup);
        tau_l = supervision_shape_torque(tau_l, sl, sup);
    }
    if (supervision_outside_window(ex, ey, sup->window2)) {
        n->track_us += c->period_us * periods;
        if (n->track_us > sup->window_us && fault == FW_FAULT_NONE)
            fault = FW_FAULT_TRACKING_LOST;
    } else {
        n->track_us = 0;
    }

    n->last[L_TICK] = n->run_period;
    n->last[L_STATE] = FW_STATE_ARMED;
    n->last[L_MODE] = n->mode;
    n->last[L_FAULT] = n->fault;
    n->last[L_X] = x;
    n->last[L_Y] = y;
    n->last[L_TH] = th;
    n->last[L_XR] = ref->xr;
    n->last[L_YR] = ref->yr;
    n->last[L_THR] = ref->thr;
    n->last[L_EX] = ex;
    n->last[L_EY] = ey;
    n->last[L_ETH] = eth;
    n->last[L_KX] = g[0];
    n->last[L_KY] = g[1];
    n->last[L_KTH] = g[2];
    n->last[L_KD] = g[3];
    n->last[L_VC] = vc;
    n->last[L_WC] = wc;
    n->last[L_V] = v;
    n->last[L_W] = w;
    n->last[L_TAU_R] = tau_r;
    n->last[L_TAU_L] = tau_l;
    n->row_ready = 1;
    if (o1 || o2 || !FX_FITS32(v) || !FX_FITS32(w) || !FX_FITS32(vr) || !FX_FITS32(wr)) {
        /* the state or the error left its range: nothing downstream can be trusted */
        n->sat_count++;
        stop_fault_tick(n, echo, FW_FAULT_OVERFLOW);
        return;
    }
    if (fault) {
        stop_stop_fault_tick(n, echo, fault);
        return;
    }
    if (o3 || o4)                 /* saturation, counted: the torque is clipped exactly */
        n->sat_count++;
    output_torque_frame(n, echo, tau_r, tau_l);
    if ((n->run_tick - 1u) % (uint32_t)FW_CONFIG(n)->telemetry_every == 0)
        output_telemetry(n);
    else if (ref->q_len != queued)
        output_ack_frame(n);      /* a segment started: a slot is free */
}
