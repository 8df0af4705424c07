# Builds the PIL harness (hil/pil/exo_pil.c) against Debian's libsimavr and libelf.
# Output goes to build/pil/ under the repository, like every other build product.
ROOT   ?= $(abspath $(dir $(lastword $(MAKEFILE_LIST)))/../..)
OUT    ?= $(ROOT)/build/pil
CC     ?= gcc
# simavr's headers are included as system headers: -Werror applies to our code, not theirs.
SIMAVR_CFLAGS := $(patsubst -I%,-isystem %,$(shell pkg-config --cflags simavr))
SIMAVR_LIBS   := $(shell pkg-config --libs simavr) -lelf
CFLAGS ?= -O2
CFLAGS += -std=c99 -Wall -Wextra -Werror $(SIMAVR_CFLAGS)

.PHONY: all clean
all: $(OUT)/exo-pil

$(OUT)/exo-pil: $(dir $(lastword $(MAKEFILE_LIST)))exo_pil.c
	@mkdir -p $(OUT)
	$(CC) $(CFLAGS) -o $@ $< $(SIMAVR_LIBS)

clean:
	rm -f $(OUT)/exo-pil
