/* The CAN wire format (firmware_py/wire.py): ids, the CRC8 of every frame (SAE J1850 over
 * the 11-bit id as two little-endian bytes and payload bytes 1..DLC-1). The bit layouts
 * of the signals are cantools' (fw_robot.c, generated from protocol/robot.dbc). */
#ifndef WIRE_H
#define WIRE_H

#include <stdint.h>

enum {
    WIRE_FW_CMD = 16, WIRE_TORQUE_CMD = 256, WIRE_WHEEL_ENC = 272, WIRE_POSE_FIX = 288,
    WIRE_REF_SEG_A = 512, WIRE_REF_SEG_B = 513, WIRE_REF_ACK = 528, WIRE_REF_ORIGIN = 544,
    WIRE_SEC_AUTH = 560, WIRE_FW_STATUS = 768, WIRE_FW_TELEM_E = 784, WIRE_FW_TELEM_K = 800,
    WIRE_SEC_STATUS = 816, WIRE_PLANT_STATUS = 1024
};
#define WIRE_TELEM_E_BITS 13
#define WIRE_TELEM_K_BITS 6

/* wire.CRC_TABLE, generated into fx_tables.c from firmware_py's own (gen_tables.py): one
 * table for the twins, which are one side of the bus; plant_sim keeps its own on purpose */
extern const uint8_t WIRE_CRC_TABLE[256];

/* wire.ID_CRC_STATE[id]: the CRC state after the id's two bytes */
uint8_t wire_id_state(uint32_t arb_id);
/* wire.frame_crc: the CRC byte of a frame (bytes 1..len-1 of data) */
uint8_t wire_frame_crc(uint32_t arb_id, const uint8_t *data, uint8_t len);
/* the DLC of one of the protocol's ids (wire.FRAMES), 0 for an id outside it */
uint8_t wire_dlc(uint32_t arb_id);

#endif
