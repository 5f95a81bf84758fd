# Uno build of the bridge with arduino-mk (Debian: arduino-mk, arduino-core-avr, gcc-avr).
#   make            -> build-uno/herkulex_bridge.elf (real servo on SoftwareSerial)
#   make BRIDGE_BUILD=sim -> build-sim/herkulex_bridge.elf (simulated servo, for simavr)
#   make BRIDGE_BUILD=57600 -> build-57600/herkulex_bridge.elf (servo link at 57600, to measure)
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
ifeq ($(BRIDGE_BUILD),57600)
  CPPFLAGS += -DBRIDGE_SERVO_BAUD=57600
  OBJDIR    = build-57600
endif
include /usr/share/arduino/Arduino.mk
