# Uno build of the bridge with arduino-mk (Debian: arduino-mk, arduino-core-avr, gcc-avr).
#   make            -> build-uno/herkulex_bridge.elf (real servo on SoftwareSerial)
#   make BRIDGE_BUILD=sim -> build-sim/herkulex_bridge.elf (simulated servo, for simavr)
BOARD_TAG    = uno
ARDUINO_DIR  = /usr/share/arduino
AVR_TOOLS_DIR = /usr
ARDUINO_LIBS = SoftwareSerial
TARGET       = herkulex_bridge
CPPFLAGS    += -DDECIMAL_DIG=__DECIMAL_DIG__
ifeq ($(BRIDGE_BUILD),sim)
  CPPFLAGS += -DBRIDGE_SIM_SERVO
  OBJDIR    = build-sim
endif
include /usr/share/arduino/Arduino.mk
