# The firmware core cross-built for a Cortex-M, as the PIL images QEMU runs
# (hil/studies/pil.py, docs/deploy.md). Run from the repository root:
#   make -f firmware_c/cortexm.mk CORE=m4     TABLE=build/paper.flut   (QEMU mps2-an386)
#   make -f firmware_c/cortexm.mk CORE=m0plus TABLE=build/paper.flut   (QEMU microbit)
# -> build/firmware_c/CORE/pil.elf, its map, the -fstack-usage (.su) and call-graph (.ci)
# files of every object. -fno-tree-loop-distribute-patterns: no loop turned into a call of
# memmove or strlen, which would link them for one short loop each. The table goes into
# flash as const data: the header that
# `lut-gen export-c` writes, included by port/cortexm/fw_table.c.
CORE    ?= m4
TABLE   ?= build/paper.flut
LUT_GEN ?= .venv/bin/lut-gen
# FIXED=1: the fixed build. The config (FirmwareConfig's defaults, FIXED_CONFIG's
# field=value pairs over them), the table as parsed, its calibration and supervision are
# computed at build time by the core's own code on the build machine (port/host/fixed_gen.c,
# with this build's capacities and kinds, checked by a second run against what the start-up
# computes) and compiled in as const data (fw_fixed.h): the image links no .flut parser,
# no calibration arithmetic, and refuses any other config or table (docs/deploy.md). It is
# linked with LTO (which folds the fixed values into the code) and compiled at HOT_OPT only
# for HOT_FIXED: under LTO, tick.c and lut_table.c at -Os take fewer instructions on the M4
# than at -O2, and the M0+ build is -Os throughout (docs/deploy.md has the figures).
FIXED   ?=
FIXED_CONFIG ?=
HOST_CC ?= gcc
HOT_FIXED_m4     := fuzzy_rules fx laws wire
HOT_FIXED_m0plus :=
# and on the M0+ the sine table's sparse layout (fx.h FX_SIN_SPARSE: 768 B less), and no
# function inlined only for being called once (its frame then adds to the caller's, which
# under LTO took the M0+'s fw_node_on_frame over 1 KiB of stack; 180 B less code too)
FIXED_CFLAGS_m4     :=
FIXED_CFLAGS_m0plus := -DFX_SIN_SPARSE -fno-inline-functions-called-once
# speed where the tick spends its instructions, size everywhere else (start-up, the
# table's checks, the commands, the frames): the files of HOT at HOT_OPT, the rest at OPT.
# These HOT files hold nearly all of a fuzzy tick's instructions on the M4 (its plugin
# profile); reference.c and pose.c at -Os save 1.3 KiB for about 100 instructions a tick.
# OPT=-O2 HOT_OPT=-O2 (or -Os both) builds everything alike.
OPT     ?= -Os
# LTO=-flto: link-time optimisation (1.8 KiB smaller on the M4, 80 instructions a fuzzy
# tick more: docs/deploy.md)
LTO     ?= $(if $(FIXED),-flto)
HOT_OPT ?= -O2
HOT     ?= fuzzy_rules lut_table tick fx laws wire
HOT_USED := $(if $(FIXED),$(HOT_FIXED_$(CORE)),$(HOT))
CROSS   ?= arm-none-eabi-
# the MCU's capacities (fw_node.h): FirmwareConfig's defaults and no more (a reference
# queue of 8 segments, a speed window of 4 ticks), the paper's table's 3 shapes and its 5
# sets (the rules inference keeps FW_MAX_SETS int32 per input and output on the stack).
# Within 2 KiB of RAM with authentication; fw_node_init refuses a config or a table beyond
# them (docs/deploy.md); the host build has the largest FirmwareConfig allows.
FW_CAPS ?= -DFW_QUEUE_MAX=8 -DFW_WINDOW_MAX=4 -DFW_MAX_SHAPES=3 -DFW_MAX_SETS=5
# the table kinds whose reader is linked (fw_node.h FW_KINDS): the table is const data of
# one known kind, the others are refused at init (cross.py passes the table's own kind)
KINDS   ?= surface rules exact
KIND_BIT_surface := FW_KINDS_SURFACE
KIND_BIT_rules   := FW_KINDS_RULES
KIND_BIT_exact   := FW_KINDS_EXACT
FW_KINDS_DEF := '-DFW_KINDS=(0$(foreach k,$(KINDS),|$(KIND_BIT_$(k))))'

ifeq ($(CORE),m4)
CPU     := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft
LDS     := mps2_an386.ld
else ifeq ($(CORE),m0plus)
CPU     := -mcpu=cortex-m0plus -mthumb
LDS     := microbit.ld
else
$(error CORE must be m4 or m0plus)
endif

SRC_DIR  ?= firmware_c/src
INC_DIR  ?= firmware_c/include
PORT_DIR := firmware_c/port/cortexm
OUT      := build/firmware_c/$(CORE)
CORE_SRC := $(filter-out $(SRC_DIR)/fw_hal_%.c,$(wildcard $(SRC_DIR)/*.c))
PORT_SRC := $(PORT_DIR)/startup.c $(PORT_DIR)/semihost.c $(PORT_DIR)/fw_table.c $(PORT_DIR)/pil_main.c
OBJS     := $(patsubst %.c,$(OUT)/obj/%.o,$(notdir $(CORE_SRC) $(PORT_SRC)))
FIXED_DEF := $(if $(FIXED),-DFW_FIXED $(FIXED_CFLAGS_$(CORE)))
FIXED_HDR := $(if $(FIXED),$(OUT)/fw_fixed.h)
CFLAGS   := -std=c99 -Wall -Wextra -Wconversion -Werror $(CPU) $(FW_CAPS) $(FW_KINDS_DEF) $(FIXED_DEF) \
            -ffunction-sections -fdata-sections -fno-common -fstack-usage -fcallgraph-info=su \
            -fno-tree-loop-distribute-patterns \
            -I$(INC_DIR) -I$(SRC_DIR) -I$(PORT_DIR) -I$(OUT)
LDFLAGS  := $(CPU) $(LTO) -nostartfiles --specs=nano.specs -Wl,--gc-sections \
            -L$(PORT_DIR) -T$(LDS) -Wl,-Map=$(OUT)/pil.map
# under LTO the code is generated at the link: its stack usage and call graph too. The PIL
# program is no part of the firmware and stays out of it, so that the node's entry points
# stay functions of their own (a port calls them from its own code) with their own bounds
NO_LTO   := pil_main semihost startup
ifneq ($(LTO),)
LDFLAGS  += -fstack-usage -fcallgraph-info=su -dumpdir $(OUT)/obj/lto-
endif

vpath %.c $(SRC_DIR) $(PORT_DIR)

.PHONY: all
all: $(OUT)/pil.elf

$(OUT)/fw_table_image.h: $(TABLE)
	mkdir -p $(OUT)
	$(LUT_GEN) export-c $(TABLE) -o $@ >/dev/null

# the fixed build's data: the generator and its check run on the build machine; the
# config is kept in a file that changes only with it, so that a new FIXED_CONFIG remakes it
ifneq ($(FIXED),)
$(shell mkdir -p $(OUT) && (echo '$(FIXED_CONFIG)' | cmp -s - $(OUT)/fixed.cfg \
    || echo '$(FIXED_CONFIG)' > $(OUT)/fixed.cfg))
HOST_FLAGS := -std=c99 -Wall -Wextra -Wconversion -Werror -O1 $(FW_CAPS) $(FW_KINDS_DEF) \
              -I$(INC_DIR) -I$(SRC_DIR)
$(OUT)/host/fixed_gen: firmware_c/port/host/fixed_gen.c $(CORE_SRC) firmware_c/cortexm.mk \
                       $(wildcard $(INC_DIR)/*.h $(SRC_DIR)/*.h)
	mkdir -p $(OUT)/host
	$(HOST_CC) $(HOST_FLAGS) -o $@ $< $(CORE_SRC)

$(OUT)/fw_fixed.h: $(OUT)/host/fixed_gen $(TABLE) $(OUT)/fixed.cfg
	$(OUT)/host/fixed_gen $(TABLE) $(FIXED_CONFIG) > $@.tmp
	$(MAKE) -s -f firmware_c/cortexm.mk fixed-check FIXED_H=$@.tmp
	mv $@.tmp $@

# does the header FIXED_H hold what the start-up computes from TABLE and FIXED_CONFIG
.PHONY: fixed-check
fixed-check:
	mkdir -p $(OUT)/host
	$(HOST_CC) $(HOST_FLAGS) '-DFW_FIXED_CHECK="$(abspath $(FIXED_H))"' -o $(OUT)/host/fixed_check \
	    firmware_c/port/host/fixed_gen.c $(CORE_SRC)
	$(OUT)/host/fixed_check $(TABLE) $(FIXED_CONFIG)
endif

$(OUT)/obj/%.o: %.c $(OUT)/fw_table_image.h $(FIXED_HDR) firmware_c/cortexm.mk $(wildcard $(INC_DIR)/*.h $(SRC_DIR)/*.h $(PORT_DIR)/*.h)
	mkdir -p $(OUT)/obj
	$(CROSS)gcc $(CFLAGS) $(if $(filter $(basename $(notdir $<)),$(NO_LTO)),,$(LTO)) $(if $(filter $(basename $(notdir $<)),$(HOT_USED)),$(HOT_OPT),$(OPT)) -c $< -o $@

$(OUT)/pil.elf: $(OBJS) $(PORT_DIR)/$(LDS) $(PORT_DIR)/cortexm.ld
	$(CROSS)gcc $(LDFLAGS) -o $@ $(OBJS)
