# fw-node-c: firmware_c's node on a Linux SocketCAN or python-can udp_multicast bus (firmware_c/port/socketcan).
# Run from the repository root:  make -f firmware_c/fw_node_c.mk  -> build/firmware_c/fw-node-c
# (linked under a temporary name, then renamed: a test running it never sees half a file)
CC      ?= gcc
CFLAGS  ?= -O2
FWC_CFLAGS := -std=c99 -Wall -Wextra -Wconversion -Werror $(CFLAGS)
SRC_DIR ?= firmware_c/src
INC_DIR ?= firmware_c/include
OUT     ?= build/firmware_c
CORE    := $(filter-out $(SRC_DIR)/fw_hal_%.c,$(wildcard $(SRC_DIR)/*.c))
HEADERS := $(wildcard $(SRC_DIR)/*.h) $(wildcard $(INC_DIR)/*.h) $(wildcard firmware_c/port/socketcan/*.h)
MAIN    := firmware_c/port/socketcan/fw_node_c.c firmware_c/port/socketcan/udp_multicast.c

.PHONY: all
all: $(OUT)/fw-node-c

$(OUT)/fw-node-c: $(CORE) $(MAIN) $(HEADERS)
	mkdir -p $(OUT)
	$(CC) $(FWC_CFLAGS) -I$(INC_DIR) -I$(SRC_DIR) -o $@.$$$$ $(CORE) $(MAIN) && mv -f $@.$$$$ $@

# the recorded calls of a firmware_py run replayed into the node on the host, each timed
# (hil/studies/pil.py replay_host, bench/firmware_c.py)
REPLAY := firmware_c/port/host/replay.c
$(OUT)/fwc-replay: $(CORE) $(REPLAY) $(HEADERS)
	mkdir -p $(OUT)
	$(CC) $(FWC_CFLAGS) -I$(INC_DIR) -I$(SRC_DIR) -o $@.$$$$ $(CORE) $(REPLAY) && mv -f $@.$$$$ $@
