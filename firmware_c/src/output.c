/* What the node sends (firmware_py/output.py). */
#include "output.h"

#include <string.h>

#include "fw_robot.h"
#include "fx.h"
#include "wire.h"

uint8_t output_next(fw_tx_t *tx, int slot)
{
    uint8_t c = tx->cnt[slot];
    tx->cnt[slot] = (uint8_t)((c + 1u) & 0xFu);
    return c;
}

int64_t output_to_mnm(int64_t tau_q16)
{
    return fx_asr(tau_q16 * 1000 + (1 << 15), 16);
}

/* the CRC byte over the packed frame, then out */
static void seal_and_send(fw_node_t *n, uint32_t id, uint8_t *data, uint8_t len)
{
    data[0] = wire_frame_crc(id, data, len);
    fw_hal_send(n->hal_ctx, id, data, len);
}

static int16_t raw16(int64_t v)      /* a 16-bit field from its low 16 bits, as Python's & */
{
    uint32_t u = (uint32_t)(v & 0xFFFF);
    return (int16_t)(u >= 32768u ? (int32_t)u - 65536 : (int32_t)u);
}

void output_torque_frame(fw_node_t *n, uint8_t echo, int64_t tau_r_q16, int64_t tau_l_q16)
{
    struct fw_robot_torque_cmd_t m;
    uint8_t d[6];
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_TORQUE);
    m.echo = (uint8_t)(echo & 0xFu);
    m.tau_r = raw16(output_to_mnm(tau_r_q16));
    m.tau_l = raw16(output_to_mnm(tau_l_q16));
    fw_robot_torque_cmd_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_TORQUE_CMD, d, 6);
}

void output_ack_frame(fw_node_t *n)
{
    struct fw_robot_ref_ack_t m;
    uint8_t d[4];
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_ACK);
    m.next_seq = n->ref.next_seq;
    m.free = (uint8_t)(FW_CONFIG(n)->queue_depth - n->ref.q_len);
    m.queued = (uint8_t)n->ref.q_len;
    fw_robot_ref_ack_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_REF_ACK, d, 4);
}

void output_sec_status_frame(fw_node_t *n)
{
    struct fw_robot_sec_status_t m;
    uint8_t d[8];
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_SEC_STATUS);
    m.lock = (uint8_t)(n->auth.is_locked ? 1 : 0);
    m.fv = n->auth.last;
    m.fails = (uint16_t)(n->auth.failed < 0xFFFFu ? n->auth.failed : 0xFFFFu);
    fw_robot_sec_status_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_SEC_STATUS, d, 8);
}

void output_status_frames(fw_node_t *n)
{
    struct fw_robot_fw_status_t m;
    uint8_t d[8];
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_STATUS);
    m.state = (uint8_t)n->state;
    m.mode = (uint8_t)n->mode;
    m.fault = (uint8_t)n->fault;
    m.drops = (uint16_t)(n->intake.drops < 0xFFFFu ? n->intake.drops : 0xFFFFu);
    m.overflows = (uint16_t)(n->sat_count < 0xFFFFu ? n->sat_count : 0xFFFFu);
    m.tick = (uint8_t)(n->run_tick & 0xFFu);
    fw_robot_fw_status_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_FW_STATUS, d, 8);
    output_ack_frame(n);
    if (n->auth.on)
        output_sec_status_frame(n);
}

void output_telem_e(fw_node_t *n)
{
    struct fw_robot_fw_telem_e_t m;
    uint8_t d[8];
    int sh = 16 - WIRE_TELEM_E_BITS;
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_TELEM_E);
    m.ex = raw16(fx_clamp(fx_rshift_round(n->last[L_EX], sh), -32768, 32767));
    m.ey = raw16(fx_clamp(fx_rshift_round(n->last[L_EY], sh), -32768, 32767));
    m.eth = raw16(((fx_and(n->ref.thr - n->pose.th, FX_MASK48) >> 16) + (1 << 15)) >> 16);
    fw_robot_fw_telem_e_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_FW_TELEM_E, d, 8);
}

void output_telem_k(fw_node_t *n)
{
    struct fw_robot_fw_telem_k_t m;
    uint8_t d[8];
    int sh = 16 - WIRE_TELEM_K_BITS;
    memset(&m, 0, sizeof m);
    m.cnt = output_next(&n->tx, TX_TELEM_K);
    m.kx = (uint16_t)fx_clamp(fx_rshift_round(n->last[L_KX], sh), 0, 8191);
    m.ky = (uint16_t)fx_clamp(fx_rshift_round(n->last[L_KY], sh), 0, 8191);
    m.kth = (uint16_t)fx_clamp(fx_rshift_round(n->last[L_KTH], sh), 0, 8191);
    m.kd = (uint16_t)fx_clamp(fx_rshift_round(n->last[L_KD], sh), 0, 8191);
    fw_robot_fw_telem_k_pack(d, &m, sizeof d);
    seal_and_send(n, WIRE_FW_TELEM_K, d, 8);
}

void output_telemetry(fw_node_t *n)
{
    output_status_frames(n);
    output_telem_e(n);
    output_telem_k(n);
}

void output_trace_row(const fw_node_t *n, int64_t row[FW_TRACE_COLUMNS])
{
    const int64_t *r = n->last;
    int k;
    for (k = 0; k < FW_ROW_COLUMNS; k++)
        row[k] = r[k];
    row[L_X] = fx_rshift_round(r[L_X], 16);
    row[L_Y] = fx_rshift_round(r[L_Y], 16);
    row[L_TH] = fx_bam_to_rad_q16((uint32_t)(r[L_TH] >> 16));
    row[L_XR] = fx_rshift_round(r[L_XR], 16);
    row[L_YR] = fx_rshift_round(r[L_YR], 16);
    row[L_THR] = fx_bam_to_rad_q16((uint32_t)(r[L_THR] >> 16));
    row[FW_ROW_COLUMNS] = n->intake.drops;
    row[FW_ROW_COLUMNS + 1] = n->intake.foreign;
    row[FW_ROW_COLUMNS + 2] = n->lag_us;
}
