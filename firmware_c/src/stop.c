/* Faults and the controlled stop (firmware_py/stop.py). */
#include "stop.h"

#include <string.h>

#include "output.h"
#include "pose.h"
#include "supervision.h"

void stop_begin(fw_stop_t *st, const int32_t enc[2])
{
    st->stopping = 1;
    st->result = FW_STOP_NONE;
    st->periods = 0;
    st->us = 0;
    st->still = 0;
    st->still_at[0] = enc[0];
    st->still_at[1] = enc[1];
}

void stop_end(fw_stop_t *st, int32_t why)
{
    st->stopping = 0;
    st->result = why;
}

void stop_enter_fault(fw_node_t *n, int32_t code)
{
    n->state = FW_STATE_FAULT;
    n->fault = code;
    n->faults++;
    /* Firmware.fault_history, its last FW_HISTORY codes */
    for (uint32_t i = 0; i + 1u < FW_HISTORY; i++)
        n->fault_history[i] = n->fault_history[i + 1u];
    n->fault_history[FW_HISTORY - 1] = (uint8_t)code;
}

/* _fault_row: the state and pose now, the tick's error, gains and speeds as computed, the
 * torque sent */
static void fault_row(fw_node_t *n, int64_t tau_r, int64_t tau_l)
{
    n->last[L_TICK] = n->run_period;
    n->last[L_STATE] = n->state;
    n->last[L_MODE] = n->mode;
    n->last[L_FAULT] = n->fault;
    n->last[L_X] = n->pose.x;
    n->last[L_Y] = n->pose.y;
    n->last[L_TH] = n->pose.th;
    n->last[L_XR] = n->ref.xr;
    n->last[L_YR] = n->ref.yr;
    n->last[L_THR] = n->ref.thr;
    n->last[L_TAU_R] = tau_r;
    n->last[L_TAU_L] = tau_l;
    n->row_ready = 1;
}

void stop_fault_tick(fw_node_t *n, uint8_t echo, int32_t code)
{
    stop_enter_fault(n, code);
    fault_row(n, 0, 0);
    output_torque_frame(n, echo, 0, 0);
    output_status_frames(n);
}

void stop_stop_fault_tick(fw_node_t *n, uint8_t echo, int32_t code)
{
    const fw_pose_t *p = &n->pose;
    int64_t tr, tl;
    stop_enter_fault(n, code);
    stop_begin(&n->stop, p->enc);
    tr = supervision_brake_torque(p->sum_s + p->sum_d, FW_SUP(n));
    tl = supervision_brake_torque(p->sum_s - p->sum_d, FW_SUP(n));
    fault_row(n, tr, tl);
    output_torque_frame(n, echo, tr, tl);
    output_status_frames(n);
}

void stop_stop_tick(fw_node_t *n, uint8_t echo, int32_t enc_r, int32_t enc_l, uint64_t now_us,
                    int64_t periods)
{
    fw_pose_t *p = &n->pose;
    fw_stop_t *st = &n->stop;
    int late = (int64_t)(now_us - n->last_enc_us) > n->stale_us;
    int64_t dr, dl, mr, ml;
    n->last_enc_us = now_us;
    if (!pose_encoder_step(p, enc_r, enc_l, FW_CAL(n),
                           (int64_t)FW_CONFIG(n)->max_counts_per_tick * periods, &dr, &dl) || late) {
        stop_end(st, late ? FW_STOP_STALE : FW_STOP_JUMP);
        output_torque_frame(n, echo, 0, 0);
        return;
    }
    pose_add_to_window(p, dr + dl, dr - dl, periods, FW_CONFIG(n)->speed_window);
    st->periods += (uint32_t)periods;
    st->us += FW_CAL(n)->period_us * periods;
    /* standstill: neither wheel more than one count (an edge it may sit on) away from
     * where it was STILL_TICKS periods ago */
    mr = pose_counter_delta(enc_r, st->still_at[0], FW_CAL(n));
    ml = pose_counter_delta(enc_l, st->still_at[1], FW_CAL(n));
    if (-1 <= mr && mr <= 1 && -1 <= ml && ml <= 1) {
        st->still += (uint32_t)periods;
    } else {
        st->still = 0;
        st->still_at[0] = enc_r;
        st->still_at[1] = enc_l;
    }
    if (st->still >= STILL_TICKS) {
        stop_end(st, FW_STOP_STANDSTILL);
        output_torque_frame(n, echo, 0, 0);
        return;
    }
    if (st->us > FW_SUP(n)->stop_us) {
        stop_end(st, FW_STOP_TIMEOUT);
        output_torque_frame(n, echo, 0, 0);
        return;
    }
    output_torque_frame(n, echo, supervision_brake_torque(p->sum_s + p->sum_d, FW_SUP(n)),
                        supervision_brake_torque(p->sum_s - p->sum_d, FW_SUP(n)));
}
