# Rotary table firmware (ATmega2560, 16 MHz) and its simavr harness.
#   make -C hardware/avr          firmware ELF + HEX and the harness library
#   make -C hardware/avr flash PORT=/dev/ttyACM0   program a real Arduino Mega 2560
# Needs: gcc-avr avr-libc (firmware), simavr libsimavr-dev (harness), a host gcc.
MCU      ?= atmega2560
F_CPU    ?= 16000000UL
BUILD    ?= build
CC_AVR   ?= avr-gcc
OBJCOPY  ?= avr-objcopy
SIZE     ?= avr-size
CC       ?= gcc
PORT     ?= /dev/ttyACM0
SIMAVR_INC ?= $(firstword $(wildcard /usr/include/simavr /usr/local/include/simavr))

CFLAGS_AVR = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Werror \
             -ffunction-sections -fdata-sections -Wl,--gc-sections

.PHONY: all firmware harness size flash clean

all: firmware harness

firmware: $(BUILD)/table_firmware.elf $(BUILD)/table_firmware.hex

harness: $(BUILD)/libavr_table_harness.so

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/table_firmware.elf: table_firmware.c table_params.h | $(BUILD)
	$(CC_AVR) $(CFLAGS_AVR) -o $@ table_firmware.c -lm

$(BUILD)/table_firmware.hex: $(BUILD)/table_firmware.elf
	$(OBJCOPY) -O ihex -R .eeprom $< $@

$(BUILD)/libavr_table_harness.so: harness.c | $(BUILD)
	$(CC) -Os -fPIC -shared -Wall -Wextra -I$(SIMAVR_INC) -I$(SIMAVR_INC)/avr -o $@ harness.c -lsimavr -lsimavrparts -lpthread

size: $(BUILD)/table_firmware.elf
	$(SIZE) -C --mcu=$(MCU) $< 2>/dev/null || $(SIZE) $<

flash: $(BUILD)/table_firmware.hex
	avrdude -p m2560 -c wiring -P $(PORT) -b 115200 -D -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
