# Firmware builds (Debian: apt-get install gcc-avr avr-libc arduino-core-avr arduino-mk)
# and the native protocol test against the shared vectors.
#   make -C firmware            all boards and the native test
#   make -C firmware uno        ATmega328P  -> $(BUILD_DIR)/uno/wmr_firmware.hex
#   make -C firmware leonardo   ATmega32u4  -> $(BUILD_DIR)/leonardo/wmr_firmware.hex
#   make -C firmware yun        ATmega32u4  -> $(BUILD_DIR)/yun/wmr_firmware.hex
#   make -C firmware test       native C unit test
#   make -C firmware sim        simavr harness -> $(BUILD_DIR)/sim/wmr_sim (libsimavr-dev)
#   make -C firmware uno-test   Uno test build (counters and clock start near their wrap)
#   make -C firmware uno-hang   Uno test build (the loop hangs 3 s after start while driving)
#   make -C firmware uno-late   Uno test build (every 8th PID tick comes 15 ms late)
#   make -C firmware run-sim    the Uno build in the harness, paced to real time
BUILD_DIR ?= $(CURDIR)/build
VECTORS ?= $(CURDIR)/../test/vectors/serial_protocol.json
CC ?= cc
NATIVE_CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O1
SIM_CFLAGS ?= -std=gnu99 -Wall -Wextra -Werror -O2 -I/usr/include/simavr -I/usr/include/simavr/parts
SIM_LIBS ?= -lsimavr -lutil -lm
SIM_ARGS ?=

BOARDS = uno leonardo yun

.PHONY: all boards test sim run-sim uno-test uno-hang uno-late clean $(BOARDS)

all: boards test

boards: $(BOARDS)

$(BOARDS):
	$(MAKE) -C wmr_firmware BOARD_TAG=$@ OBJDIR=$(BUILD_DIR)/$@ TARGET=wmr_firmware

$(BUILD_DIR)/native/test_wmr_protocol: test/test_wmr_protocol.c wmr_firmware/wmr_protocol.c wmr_firmware/wmr_protocol.h
	mkdir -p $(dir $@)
	$(CC) $(NATIVE_CFLAGS) -Iwmr_firmware -o $@ test/test_wmr_protocol.c wmr_firmware/wmr_protocol.c -lm

test: $(BUILD_DIR)/native/test_wmr_protocol
	$< $(VECTORS)

$(BUILD_DIR)/sim/wmr_sim: sim/wmr_sim.c
	mkdir -p $(dir $@)
	$(CC) $(SIM_CFLAGS) -o $@ $< $(SIM_LIBS)

sim: $(BUILD_DIR)/sim/wmr_sim

# Never flashed: for test/test_firmware_sim.py only.
uno-test:
	$(MAKE) -C wmr_firmware BOARD_TAG=uno OBJDIR=$(BUILD_DIR)/uno-test TARGET=wmr_firmware \
		WMR_TEST_FLAGS=-DWMR_TEST_WRAP

uno-hang:
	$(MAKE) -C wmr_firmware BOARD_TAG=uno OBJDIR=$(BUILD_DIR)/uno-hang TARGET=wmr_firmware \
		WMR_TEST_FLAGS=-DWMR_TEST_HANG

uno-late:
	$(MAKE) -C wmr_firmware BOARD_TAG=uno OBJDIR=$(BUILD_DIR)/uno-late TARGET=wmr_firmware \
		WMR_TEST_FLAGS=-DWMR_TEST_LATE_TICK

run-sim: uno sim
	$(BUILD_DIR)/sim/wmr_sim $(SIM_ARGS) $(BUILD_DIR)/uno/wmr_firmware.elf

clean:
	rm -rf $(BUILD_DIR)
