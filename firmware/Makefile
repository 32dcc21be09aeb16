# The DAQ firmware core (docs/firmware.md).  A C compiler is required (gcc or clang).
#   make -C firmware host      the host build for the emulator: build/host/libdaqfw.so
#   make -C firmware check     C unit tests, the same under ASan+UBSan, the decoder fuzz run
#   make -C firmware teensy41  the cross-build for the Teensy 4.1 (arm-none-eabi-gcc)
#   make -C firmware isr-cost  instructions of the sample ISR on the host build (valgrind)
CC      ?= cc
BUILD   := build
CSTD    := -std=c11 -Wall -Wextra -Werror -pedantic
INC     := -Iinclude
CORE    := src/proto.c src/daq.c
HDRS    := $(wildcard include/daqfw/*.h)
HOST    := port/host/board_host.c
FUZZ_FRAMES ?= 1000000
FUZZ_SEED   ?= 20240601

.PHONY: host check unit unit-san fuzz teensy41 isr-cost mps2an500 clean

host: $(BUILD)/host/libdaqfw.so

# written under a temporary name and renamed: a process loading it never sees half a file
$(BUILD)/host/libdaqfw.so: $(CORE) $(HOST) $(HDRS) Makefile
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -O2 -fPIC -shared -o $@.tmp.$$$$ $(CORE) $(HOST) && mv -f $@.tmp.$$$$ $@

$(BUILD)/test/test_core: tests/test_core.c tests/check.h tests/fake_board.c tests/fake_board.h $(CORE) $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -Itests -O1 -g -o $@ tests/test_core.c tests/fake_board.c $(CORE)

$(BUILD)/san/test_core: tests/test_core.c tests/check.h tests/fake_board.c tests/fake_board.h $(CORE) $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -Itests -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -fno-omit-frame-pointer -o $@ tests/test_core.c tests/fake_board.c $(CORE)

$(BUILD)/san/fuzz_decoder: tests/fuzz_decoder.c tests/fake_board.c tests/fake_board.h $(CORE) $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -Itests -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -fno-omit-frame-pointer -o $@ tests/fuzz_decoder.c tests/fake_board.c $(CORE)

# the Teensy port's hardware-free parts on the host: the USB control logic and descriptors,
# the FlexSPI NOR configuration block
T41_HOSTSRC := port/teensy41/usb_ctrl.c port/teensy41/flexspi_nor_config.c
T41_HOSTHDR := port/teensy41/usb_ctrl.h port/teensy41/flexspi_nor_config.h

$(BUILD)/test/test_usb: tests/test_usb.c tests/check.h $(T41_HOSTSRC) $(T41_HOSTHDR)
	@mkdir -p $(@D)
	$(CC) $(CSTD) -Iport/teensy41 -Itests -O1 -g -o $@ tests/test_usb.c $(T41_HOSTSRC)

$(BUILD)/san/test_usb: tests/test_usb.c tests/check.h $(T41_HOSTSRC) $(T41_HOSTHDR)
	@mkdir -p $(@D)
	$(CC) $(CSTD) -Iport/teensy41 -Itests -O1 -g -fsanitize=address,undefined -fno-sanitize-recover=all \
	  -fno-omit-frame-pointer -o $@ tests/test_usb.c $(T41_HOSTSRC)

unit: $(BUILD)/test/test_core $(BUILD)/test/test_usb
	$(BUILD)/test/test_core
	$(BUILD)/test/test_usb

unit-san: $(BUILD)/san/test_core $(BUILD)/san/test_usb
	$(BUILD)/san/test_core
	$(BUILD)/san/test_usb

fuzz: $(BUILD)/san/fuzz_decoder
	$(BUILD)/san/fuzz_decoder $(FUZZ_FRAMES) $(FUZZ_SEED)

check: unit unit-san fuzz

# ------------------------------------------------------------------ ISR cost on the host build
$(BUILD)/bench/isr_cost: tests/isr_cost.c tests/fake_board.c tests/fake_board.h $(CORE) $(HDRS)
	@mkdir -p $(@D)
	$(CC) $(CSTD) $(INC) -Itests -O2 -g -o $@ tests/isr_cost.c tests/fake_board.c $(CORE)

# instructions per call of each scenario's wrapper (inclusive), from callgrind's own report
isr-cost: $(BUILD)/bench/isr_cost
	valgrind --tool=callgrind --callgrind-out-file=$(BUILD)/bench/callgrind.out \
	  $(BUILD)/bench/isr_cost > /dev/null 2> $(BUILD)/bench/valgrind.log
	callgrind_annotate --inclusive=yes --threshold=100 $(BUILD)/bench/callgrind.out \
	  > $(BUILD)/bench/annotate.txt
	@awk '/isr_cost.c:isr_[a-z]+ \[/ { gsub(",", "", $$1); match($$0, /isr_[a-z]+ \[/); \
	  name = substr($$0, RSTART, RLENGTH - 2); n = (name ~ /idle|typical/) ? 10000 : 200; \
	  printf "%-12s %7.0f instructions per ISR (x86-64, -O2, %d calls)\n", name, $$1 / n, n }' \
	  $(BUILD)/bench/annotate.txt

clean:
	rm -rf $(BUILD)

# ------------------------------------------------------------------ Teensy 4.1 cross-build
XCC     ?= arm-none-eabi-gcc
XSIZE   ?= arm-none-eabi-size
XFLAGS  := -mcpu=cortex-m7 -mthumb -mfpu=fpv5-d16 -mfloat-abi=hard -O2 -ffunction-sections \
           -fdata-sections -ffreestanding
T41     := port/teensy41
T41_SRC := $(CORE) $(T41)/port.c $(T41)/startup.c $(T41)/usb_cdc.c $(T41)/usb_ctrl.c \
           $(T41)/flexspi_nor_config.c port/cortexm/cortexm.c
T41_HDR := $(HDRS) $(wildcard $(T41)/*.h) $(T41)/teensy41.ld

$(BUILD)/teensy41/gripperd-daq.elf: $(T41_SRC) $(T41_HDR) Makefile
	@mkdir -p $(@D)
	$(XCC) $(CSTD) $(XFLAGS) $(INC) -I$(T41) -T $(T41)/teensy41.ld -nostartfiles \
	  --specs=nano.specs -Wl,--gc-sections -Wl,-Map=$(BUILD)/teensy41/gripperd-daq.map \
	  -o $@ $(T41_SRC)

XOBJCOPY ?= arm-none-eabi-objcopy

# the boot header as the ROM reads it from flash offset 0: the configuration block's tag
# 'FCFB' and version 'V' 1.0.0, the read sequence's first LUT word (CMD 0xEB on one pad,
# RADDR 24 bits on four), the IVT's header at 0x1000 (tag 0xD1, length 32, version 0x41)
$(BUILD)/teensy41/boot.bin: $(BUILD)/teensy41/gripperd-daq.elf
	$(XOBJCOPY) -O binary -j .boot $< $@
	@test "$$(od -An -tx1 -N8 $@ | tr -d ' \n')" = 4643464200000156 || \
	  { echo "boot.bin: no FCFB tag/version at offset 0"; rm -f $@; exit 1; }
	@test "$$(od -An -tx4 -j128 -N4 $@ | tr -d ' \n')" = 0a1804eb || \
	  { echo "boot.bin: LUT[0] is not CMD 0xEB / RADDR 24"; rm -f $@; exit 1; }
	@test "$$(od -An -tx1 -j4096 -N4 $@ | tr -d ' \n')" = d1002041 || \
	  { echo "boot.bin: no IVT at 0x1000"; rm -f $@; exit 1; }

teensy41: $(BUILD)/teensy41/gripperd-daq.elf $(BUILD)/teensy41/boot.bin
	@echo "boot header: FCFB block at 0x60000000 (read LUT 0xEB quad), IVT at 0x60001000"
	$(XSIZE) -A $< | grep -E '^(section|\.boot|\.flashtext|\.text|\.data|\.bss|\.ARM\.exidx)'
	@$(XSIZE) -A $< | awk '$$1 ~ /^\.(boot|flashtext|ARM\.exidx)$$/ { f += $$2 } \
	  $$1 ~ /^\.(text|data)$$/ { f += $$2; r += $$2 } $$1 == ".bss" { r += $$2 } \
	  END { printf "flash %d bytes (of 7936 KiB; incl. the 8 KiB boot header), RAM %d bytes (of 512 KiB OCRAM2: code, data, bss; plus the stack)\n", f, r }'

# ------------------------------------------------------------------ QEMU mps2-an500 (a test)
QEMU_SRC := $(CORE) port/mps2an500/port.c port/cortexm/cortexm.c

$(BUILD)/mps2an500/gripperd-qemu.elf: $(QEMU_SRC) $(HDRS) port/mps2an500/mps2.ld Makefile
	@mkdir -p $(@D)
	$(XCC) $(CSTD) $(XFLAGS) $(INC) -T port/mps2an500/mps2.ld -nostartfiles --specs=nano.specs \
	  -Wl,--gc-sections -o $@ $(QEMU_SRC)

mps2an500: $(BUILD)/mps2an500/gripperd-qemu.elf
