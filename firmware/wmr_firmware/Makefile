# arduino-mk build of the sketch; use ../Makefile (make -C firmware uno|leonardo|yun).
ARDUINO_DIR ?= /usr/share/arduino
ARDMK_DIR ?= /usr/share/arduino
AVR_TOOLS_DIR ?= /usr
BOARD_TAG ?= uno
ARDUINO_LIBS =
# Debian's avr-gcc 5.4 <float.h> hides DECIMAL_DIG from C++11, which the
# Arduino 1.8 core's WString.cpp needs.
CPPFLAGS += -DDECIMAL_DIG=__DECIMAL_DIG__
# The IDE's board macro (ARDUINO_AVR_UNO, _LEONARDO, _YUN); arduino-mk 1.5 omits it.
CPPFLAGS += -DARDUINO_AVR_$(shell echo $(BOARD_TAG) | tr a-z A-Z)
# Test-only builds (../Makefile uno-test): e.g. -DWMR_TEST_WRAP.
CPPFLAGS += $(WMR_TEST_FLAGS)
include $(ARDMK_DIR)/Arduino.mk
