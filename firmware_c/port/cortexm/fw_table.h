/* The .flut artifact as const data in flash: fw_table.c includes the header that
 * `lut-gen export-c build/paper.flut -o BUILD/fw_table_image.h` wrote (its
 * fw_table_image array is the file's exact bytes, CRC included), and fw_node_init reads
 * it in place: no copy in RAM. The fixed build (FIXED=1) holds instead the bytes the tick
 * reads, which port/host/fixed_gen.c wrote into BUILD/fw_fixed.h with the parsed table. */
#ifndef FW_TABLE_H
#define FW_TABLE_H

#include <stdint.h>

extern const uint8_t *const fw_table;
extern const uint32_t fw_table_len;

#endif
