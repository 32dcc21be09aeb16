# gripperd: `make demo` and `make test` bootstrap .venv from pyproject.toml when it is missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint bench soak clean install-service schemas daqcore-san gripcore-san

# the install also builds the DAQ driver's C core (drivers/_daqcore.c with the firmware's codec),
# the fused GRIP tick in C (gripperd/_gripcore.c) and the allocator-call counter of the tests and
# the bench (gripperd/_alloccount.c); without a C compiler they are left out: the driver runs its
# Python core (drivers/daq_core.py), the supervisor the generated step, and the allocation
# figures are skipped
$(STAMP): pyproject.toml drivers/_daqcore.c firmware/src/proto.c firmware/include/daqfw/proto.h \
          gripperd/_gripcore.c gripperd/_alloccount.c
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	rm -f drivers/_daqcore.*.so gripperd/_gripcore.*.so gripperd/_alloccount.*.so
	$(BIN)/python -m pip install --quiet -e '.[test]'
	@$(BIN)/python -c "from gripperd.drivers import daq_core; print('DAQ driver core:', daq_core.CORE)"
	@$(BIN)/python -c "from gripperd import gripstep; print('GRIP step core:', gripstep.CORE)"
	@$(BIN)/python -c "import importlib.util as u; print('allocation counter:', \
	  'built' if u.find_spec('gripperd._alloccount') else 'not built (no C compiler?)')"
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m gripperd.demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache

test: $(STAMP) lint firmware-check daqcore-san gripcore-san
	$(BIN)/python -m pytest

# The C extensions built with ASan+UBSan (SAN_CC), and their tests run on those builds (SAN_RUN:
# the sanitizer runtimes preloaded, the first error fatal)
SAN_CC = $(CC) -std=c11 -O1 -g -fno-omit-frame-pointer -fsanitize=address,undefined \
  -fno-sanitize-recover=undefined -Wall -Wextra -Werror -fPIC -shared \
  -I"$$($(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
SAN_RUN = LD_PRELOAD="$$($(CC) -print-file-name=libasan.so) $$($(CC) -print-file-name=libubsan.so)" \
  ASAN_OPTIONS=detect_leaks=0 UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1

# The DAQ driver's C core (drivers/_daqcore.c) under its tests: both cores compared on scripted
# sessions and on fuzzed link bytes, the driver's tests on it, and the emulator's over a pty (the
# port's descriptor read and written in C: the plant read, lost and corrupted frames, a lost link)
SAN_SO := build/san/_daqcore.so
daqcore-san: $(STAMP)
	@mkdir -p build/san
	$(SAN_CC) -Ifirmware/include drivers/_daqcore.c firmware/src/proto.c -o $(SAN_SO)
	$(SAN_RUN) GRIPPERD_DAQ_CORE_LIB=$(SAN_SO) $(BIN)/python -m pytest -p no:cacheprovider \
	  tests/test_daq_core.py tests/test_daq.py tests/test_emulator.py \
	  -k "not test_emulator or measures_the_delay or allocates or dropped or corrupted or disconnect"

# The fused GRIP tick in C (gripperd/_gripcore.c) under its tests: bit for bit against the
# generated Python step, fuzzed inputs, and the fused step's composition tests
GRIP_SAN_SO := build/san/_gripcore.so
gripcore-san: $(STAMP)
	@mkdir -p build/san
	$(SAN_CC) gripperd/_gripcore.c -o $(GRIP_SAN_SO)
	$(SAN_RUN) GRIPPERD_GRIP_CORE_LIB=$(GRIP_SAN_SO) $(BIN)/python -m pytest -p no:cacheprovider \
	  tests/test_gripcore.py tests/test_gripstep.py

# the JSON Schemas in docs/ (protocol and configuration), generated from the pydantic models
schemas: $(STAMP)
	$(BIN)/gripperd schemas

bench: $(STAMP)
	$(BIN)/python bench/run.py

# Hostile load on the bench path (lockstep DAQ emulator): SOAK_S=600 is the full 10 minutes;
# SOAK_S=60 a short one.  bench/flood.py: a status flood at 10x the per-client limit.
SOAK_S ?= 600
soak: $(STAMP)
	SOAK_S=$(SOAK_S) $(BIN)/python bench/soak.py
	$(BIN)/python bench/flood.py

# As root: the systemd service, its user, /etc/gripperd and /opt/gripperd/venv
# (docs/bench-setup.md). `make install-service ARGS=--dry-run` shows what it would do.
install-service:
	bash scripts/install-service.sh $(ARGS)

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .ruff_cache
	rm -f drivers/_daqcore.*.so gripperd/_gripcore.*.so gripperd/_alloccount.*.so

# The DAQ firmware (firmware/, docs/firmware.md); a C compiler is required.
# firmware-check: C unit tests, the same under ASan+UBSan, the decoder fuzz run, the host library
# the emulator loads.  firmware: the Teensy 4.1 cross-build (installs arm-none-eabi-gcc as root
# from Debian's packages when it is missing) and its flash/RAM use.
.PHONY: firmware firmware-check firmware-isr-cost firmware-clean

firmware-check:
	$(MAKE) -s -C firmware check host

firmware:
	@command -v arm-none-eabi-gcc >/dev/null || { apt-get update -qq && \
	  apt-get install -y -qq gcc-arm-none-eabi libnewlib-arm-none-eabi; }
	$(MAKE) -s -C firmware teensy41

firmware-isr-cost:
	@command -v valgrind >/dev/null || { apt-get update -qq && apt-get install -y -qq valgrind; }
	$(MAKE) -s -C firmware isr-cost

firmware-clean:
	$(MAKE) -s -C firmware clean

clean: firmware-clean
