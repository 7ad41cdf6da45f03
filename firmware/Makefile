# Firmware builds (Debian: apt-get install gcc-avr avr-libc arduino-core-avr arduino-mk)
# and the native protocol test against the shared vectors.
#   make -C firmware            all boards and the native test
#   make -C firmware uno        ATmega328P  -> $(BUILD_DIR)/uno/wmr_firmware.hex
#   make -C firmware leonardo   ATmega32u4  -> $(BUILD_DIR)/leonardo/wmr_firmware.hex
#   make -C firmware yun        ATmega32u4  -> $(BUILD_DIR)/yun/wmr_firmware.hex
#   make -C firmware test       native C unit test
BUILD_DIR ?= $(CURDIR)/build
VECTORS ?= $(CURDIR)/../test/vectors/serial_protocol.json
CC ?= cc
NATIVE_CFLAGS ?= -std=c99 -Wall -Wextra -Werror -pedantic -O1

BOARDS = uno leonardo yun

.PHONY: all boards test clean $(BOARDS)

all: boards test

boards: $(BOARDS)

$(BOARDS):
	$(MAKE) -C wmr_firmware BOARD_TAG=$@ OBJDIR=$(BUILD_DIR)/$@ TARGET=wmr_firmware

$(BUILD_DIR)/native/test_wmr_protocol: test/test_wmr_protocol.c wmr_firmware/wmr_protocol.c wmr_firmware/wmr_protocol.h
	mkdir -p $(dir $@)
	$(CC) $(NATIVE_CFLAGS) -Iwmr_firmware -o $@ test/test_wmr_protocol.c wmr_firmware/wmr_protocol.c -lm

test: $(BUILD_DIR)/native/test_wmr_protocol
	$< $(VECTORS)

clean:
	rm -rf $(BUILD_DIR)
