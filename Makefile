# Pearlrig build. `make` builds build/pearlrig; see README for the other targets.
# SAN=1 builds with AddressSanitizer + UndefinedBehaviorSanitizer into build/san/.

PREFIX ?= /usr/local
DESTDIR ?=

ifeq ($(SAN),1)
BUILD ?= build/san
SANFLAGS := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined
else
BUILD ?= build
SANFLAGS :=
endif

CC ?= cc
CXX ?= g++
OPTFLAGS ?= -O2 -g
WARNFLAGS := -Wall -Wextra -Wshadow -Wstrict-prototypes -Wmissing-prototypes
CPPFLAGS += -Icore -I$(BUILD)/gen -D_DEFAULT_SOURCE -MMD -MP
CFLAGS += -std=c11 -fcx-fortran-rules $(OPTFLAGS) $(WARNFLAGS) -fopenmp $(SANFLAGS)
CXXFLAGS += -std=c++17 $(OPTFLAGS) -Wall -Wextra -fopenmp $(SANFLAGS)
LDFLAGS += -fopenmp $(SANFLAGS)
LDLIBS += -lm

CMOCKA_CFLAGS := $(shell pkg-config --cflags cmocka 2>/dev/null)
CMOCKA_LIBS := $(shell pkg-config --libs cmocka 2>/dev/null || echo -lcmocka)
# Debian 12's small libopencv-*-dev packages ship no opencv4.pc; only libopencv-dev does.
OPENCV_CFLAGS := $(shell pkg-config --cflags opencv4 2>/dev/null || echo -I/usr/include/opencv4)
OPENCV_LIBS := $(shell pkg-config --libs opencv4 2>/dev/null || \
	echo -lopencv_imgcodecs -lopencv_imgproc -lopencv_core)
LDLIBS += $(OPENCV_LIBS)
INIH_LIBS := $(shell pkg-config --libs inih 2>/dev/null || echo -linih)
LDLIBS += $(INIH_LIBS)

DATA_CSV := $(sort $(wildcard data/*.csv))
CORE_SRC := $(sort $(wildcard core/*.c))
CORE_CXX_SRC := $(sort $(wildcard core/*.cpp))
FIRMWARE_SRC := $(sort $(wildcard firmware/*.c))
TEST_SRC := $(sort $(wildcard tests/core/test_*.c))
BENCH_SRC := $(sort $(wildcard bench/bench_*.c))

CORE_OBJ := $(CORE_SRC:%.c=$(BUILD)/%.o) $(CORE_CXX_SRC:%.cpp=$(BUILD)/%.o) \
	$(BUILD)/gen/data_tables.o
FIRMWARE_OBJ := $(FIRMWARE_SRC:%.c=$(BUILD)/%.o)
CORE_LIB := $(BUILD)/libpearlcore.a
TEST_BIN := $(TEST_SRC:tests/core/%.c=$(BUILD)/tests/%)
BENCH_BIN := $(BENCH_SRC:bench/%.c=$(BUILD)/bench/%)
PEARLRIG := $(BUILD)/pearlrig

.PHONY: all deps test test-run run run-main bench bench-run clean install tests
.DEFAULT_GOAL := all
# keep test and bench objects between runs
.SECONDARY:

all: $(PEARLRIG)

# Missing Debian packages are installed (as root) or named (otherwise) before anything builds.
deps:
	@sh tools/ensure-deps.sh

$(BUILD)/gen/data_tables.c: tools/csv2c.awk $(DATA_CSV)
	@mkdir -p $(@D)
	awk -f tools/csv2c.awk $(DATA_CSV) > $@.tmp && mv $@.tmp $@

$(BUILD)/%.o: %.c
	@mkdir -p $(@D)
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

# C++ only in the shims for libraries with no C API (core/image_cv.cpp; see shared/DESIGN.md).
$(BUILD)/%.o: %.cpp
	@mkdir -p $(@D)
	$(CXX) $(CPPFLAGS) $(OPENCV_CFLAGS) $(CXXFLAGS) -c $< -o $@

$(BUILD)/gen/data_tables.o: $(BUILD)/gen/data_tables.c
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(CORE_LIB): $(CORE_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(PEARLRIG): $(FIRMWARE_OBJ) $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(LDLIBS) -o $@

$(BUILD)/tests/%.o: tests/core/%.c
	@mkdir -p $(@D)
	$(CC) $(CPPFLAGS) $(CMOCKA_CFLAGS) $(CFLAGS) -c $< -o $@

$(BUILD)/tests/%: $(BUILD)/tests/%.o $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(CMOCKA_LIBS) $(LDLIBS) -o $@

$(BUILD)/bench/%.o: bench/%.c
	@mkdir -p $(@D)
	$(CC) $(CPPFLAGS) $(CFLAGS) -Ibench -c $< -o $@

$(BUILD)/bench/%: $(BUILD)/bench/%.o $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(LDLIBS) -o $@

tests: $(PEARLRIG) $(TEST_BIN)

test: deps
	@$(MAKE) --no-print-directory test-run

test-run: tests
	@sh tests/run.sh $(BUILD)

run: deps
	@$(MAKE) --no-print-directory run-main

run-main: $(PEARLRIG)
	$(PEARLRIG) nacre

bench: deps
	@$(MAKE) --no-print-directory bench-run

bench-run: $(PEARLRIG) $(BENCH_BIN)
	@for b in $(BENCH_BIN); do $$b || exit 1; done

install: $(PEARLRIG)
	install -D -m 0755 $(PEARLRIG) $(DESTDIR)$(PREFIX)/bin/pearlrig

clean:
	rm -rf build

-include $(CORE_OBJ:.o=.d) $(FIRMWARE_OBJ:.o=.d) $(TEST_BIN:=.d) $(BENCH_BIN:=.d)
