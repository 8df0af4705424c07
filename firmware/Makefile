# exomuscle firmware: the portable core with the AVR back end (make avr) or the SIL back end
# (make sil).  The generated headers (exo_design.h, exo_protocol.h) come from `exo codegen`;
# point GENERATED_DIR at them.  Outputs go under BUILD_DIR (git-ignored build/ by default).
#
#   make avr  [GENERATED_DIR=..] [BUILD_DIR=..] [PIL=1]  -> $(BUILD_DIR)/avr/exo.{elf,hex,map}, size
#   make sil  [GENERATED_DIR=..] [BUILD_DIR=..]          -> $(BUILD_DIR)/sil/libexo_sil.so
#   make test [GENERATED_DIR=..] [BUILD_DIR=..]          -> native unit tests of the core
#
# PIL=1 adds the AVR_MCU section simavr reads (never in a flashed build): the ELF and hex go
# to $(BUILD_DIR)/avr-pil instead.

FW_DIR := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
ROOT := $(abspath $(FW_DIR)/..)
BUILD_DIR ?= $(ROOT)/build
GENERATED_DIR ?= $(BUILD_DIR)/generated

CORE_SRC := $(wildcard $(FW_DIR)/core/*.c)
CORE_HDR := $(wildcard $(FW_DIR)/core/*.h) $(FW_DIR)/hal/hal.h $(FW_DIR)/hal/hal_config.h
GEN_HDR := $(GENERATED_DIR)/exo_design.h $(GENERATED_DIR)/exo_protocol.h
WARN := -std=c99 -Wall -Wextra -Werror -Wshadow -Wstrict-prototypes -Wmissing-prototypes
INC := -I$(FW_DIR)/core -I$(FW_DIR)/hal -I$(GENERATED_DIR)

# ---------------------------------------------------------------- AVR
AVR_CC := avr-gcc
AVR_OBJCOPY := avr-objcopy
AVR_SIZE := avr-size
MCU := atmega2560
F_CPU := 16000000UL
ifeq ($(PIL),1)
AVR_OUT := $(BUILD_DIR)/avr-pil
SIMAVR_INC ?= /usr/include/simavr
AVR_DEFS := -DEXO_PIL -idirafter $(SIMAVR_INC)
# keep the .mmcu section through --gc-sections, where simavr looks for it
AVR_PIL_LDFLAGS := -Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000
else
AVR_OUT := $(BUILD_DIR)/avr
AVR_DEFS :=
AVR_PIL_LDFLAGS :=
endif
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DHAL_BACKEND_AVR $(AVR_DEFS) $(WARN) -O2 \
	-ffunction-sections -fdata-sections -I$(FW_DIR)/hal/avr $(INC)
STACK_USAGE := -fstack-usage
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections -Wl,-Map=$(AVR_OUT)/exo.map $(AVR_PIL_LDFLAGS)
AVR_SRC := $(CORE_SRC) $(wildcard $(FW_DIR)/hal/avr/*.c)
AVR_OBJ := $(patsubst $(FW_DIR)/%.c,$(AVR_OUT)/obj/%.o,$(AVR_SRC))

# ---------------------------------------------------------------- SIL (native)
CC ?= gcc
SIL_OUT := $(BUILD_DIR)/sil
SIL_CFLAGS := -DHAL_BACKEND_SIL $(WARN) -O2 -fPIC -fvisibility=hidden -I$(FW_DIR)/hal/sil $(INC)
SIL_SRC := $(CORE_SRC) $(wildcard $(FW_DIR)/hal/sil/*.c)
SIL_OBJ := $(patsubst $(FW_DIR)/%.c,$(SIL_OUT)/obj/%.o,$(SIL_SRC))
TEST_OUT := $(BUILD_DIR)/test

.PHONY: all avr sil test clean check-generated
all: avr sil

check-generated:
	@test -f $(GENERATED_DIR)/exo_design.h -a -f $(GENERATED_DIR)/exo_protocol.h || \
	  { echo "firmware: no generated headers in $(GENERATED_DIR); run: exo codegen DESIGN.json --out $(GENERATED_DIR)" >&2; exit 1; }

avr: check-generated $(AVR_OUT)/exo.hex
	@$(AVR_SIZE) -A $(AVR_OUT)/exo.elf > $(AVR_OUT)/size.txt
	@$(AVR_SIZE) --format=avr --mcu=$(MCU) $(AVR_OUT)/exo.elf

$(AVR_OUT)/obj/%.o: $(FW_DIR)/%.c $(CORE_HDR) $(GEN_HDR) $(wildcard $(FW_DIR)/hal/avr/*.h)
	@mkdir -p $(dir $@)
	$(AVR_CC) $(AVR_CFLAGS) $(STACK_USAGE) -c $< -o $@

# naked, frameless: -fstack-usage refuses it
$(AVR_OUT)/obj/hal/avr/init3.o: STACK_USAGE :=

$(AVR_OUT)/exo.elf: $(AVR_OBJ)
	$(AVR_CC) $(AVR_LDFLAGS) $^ -o $@

$(AVR_OUT)/exo.hex: $(AVR_OUT)/exo.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@.tmp && mv $@.tmp $@

sil: check-generated $(SIL_OUT)/libexo_sil.so

$(SIL_OUT)/obj/%.o: $(FW_DIR)/%.c $(CORE_HDR) $(GEN_HDR) $(wildcard $(FW_DIR)/hal/sil/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(SIL_CFLAGS) -c $< -o $@

$(SIL_OUT)/libexo_sil.so: $(SIL_OBJ)
	$(CC) -shared -o $@.tmp $^ && mv $@.tmp $@

# The core's unit tests: the test runner, the core and the SIL back end, with every symbol
# visible and the sanitizers on.
test: check-generated $(TEST_OUT)/test_core
	$(TEST_OUT)/test_core

$(TEST_OUT)/test_core: $(FW_DIR)/tests/test_core.c $(CORE_SRC) $(wildcard $(FW_DIR)/hal/sil/*.c) $(CORE_HDR) $(GEN_HDR)
	@mkdir -p $(dir $@)
	$(CC) -DHAL_BACKEND_SIL $(WARN) -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -I$(FW_DIR)/hal/sil $(INC) $(FW_DIR)/tests/test_core.c $(CORE_SRC) \
	  $(wildcard $(FW_DIR)/hal/sil/*.c) -o $@ -lm

clean:
	rm -rf $(BUILD_DIR)/avr $(BUILD_DIR)/avr-pil $(SIL_OUT) $(TEST_OUT)
