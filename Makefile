# Pearlrig build. `make` builds build/pearlrig; see README for the other targets.
# SAN=1 builds with AddressSanitizer + UndefinedBehaviorSanitizer into build/san/.
#
# Layers (docs/architecture.md): core/ (libpearlcore.a), hal/ + sim/ (libpearlhw.a),
# firmware/ (libpearlfw.a + main.o). Unit tests: tests/core/ link core only; tests/hal/,
# tests/sim/ and tests/firmware/ link every layer with the fakes in tests/fakes/ in place of
# libgpiod (a link-time fake), so no GPIO chip is needed.

PREFIX ?= /usr/local
DESTDIR ?=

# MPI=1 (issue 7): `pearlrig optimize` splits its population across MPI ranks (Open MPI, with
# mpicc's flags: pkg-config ompi-c, else mpicc --showme); objects in build/mpi/. `make test`
# builds that program too (when mpicc is installed) and tests/cli/test_optimize.sh runs it
# under mpirun -np 2 against the one-process plan; `make test-mpi` runs that test alone.
ifeq ($(MPI),1)
BUILD ?= build/mpi
MPI_CFLAGS := $(shell pkg-config --cflags ompi-c 2>/dev/null || mpicc --showme:compile)
MPI_LIBS := $(shell pkg-config --libs ompi-c 2>/dev/null || mpicc --showme:link)
endif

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
CPPFLAGS += -Icore -Ihal -Isim -Ifirmware -I$(BUILD)/gen -D_DEFAULT_SOURCE -MMD -MP
CFLAGS += -std=c11 -fcx-fortran-rules $(OPTFLAGS) $(WARNFLAGS) -fopenmp -pthread $(SANFLAGS)
CXXFLAGS += -std=c++17 $(OPTFLAGS) -Wall -Wextra -fopenmp -pthread $(SANFLAGS)
LDFLAGS += -fopenmp -pthread $(SANFLAGS)

# pkg-config where the package ships a .pc file, the plain library otherwise.
pkg_libs = $(shell pkg-config --libs $(1) 2>/dev/null || echo $(2))
pkg_cflags = $(shell pkg-config --cflags $(1) 2>/dev/null || echo $(2))

CMOCKA_CFLAGS := $(call pkg_cflags,cmocka,)
CMOCKA_LIBS := $(call pkg_libs,cmocka,-lcmocka)
# Debian 12's small libopencv-*-dev packages ship no opencv4.pc; only libopencv-dev does.
OPENCV_CFLAGS := $(call pkg_cflags,opencv4,-I/usr/include/opencv4)
OPENCV_LIBS := $(call pkg_libs,opencv4,-lopencv_imgcodecs -lopencv_imgproc -lopencv_core)
LIBCAMERA_CFLAGS := $(call pkg_cflags,libcamera,-I/usr/include/libcamera)
LIBCAMERA_LIBS := $(call pkg_libs,libcamera,-lcamera -lcamera-base)
GPIOD_LIBS := $(call pkg_libs,libgpiod,-lgpiod)
# libjpeg-turbo (libjpeg62-turbo-dev): core/jpeg_error.c reads a JPEG's own tables
JPEG_CFLAGS := $(call pkg_cflags,libjpeg,)
JPEG_LIBS := $(call pkg_libs,libjpeg,-ljpeg)
CPPFLAGS += $(JPEG_CFLAGS)
COMMON_LIBS := $(OPENCV_LIBS) $(call pkg_libs,inih,-linih) $(call pkg_libs,nlopt,-lnlopt) \
	$(call pkg_libs,sqlite3,-lsqlite3) $(call pkg_libs,libv4l2,-lv4l2) $(LIBCAMERA_LIBS) \
	$(JPEG_LIBS) -lm
# the program links the real libgpiod; hal/sim/firmware tests link tests/fakes instead
LDLIBS += $(GPIOD_LIBS) $(COMMON_LIBS)
TEST_LDLIBS := $(CMOCKA_LIBS) $(COMMON_LIBS)
ifeq ($(MPI),1)
CPPFLAGS += -DPEARLRIG_MPI $(MPI_CFLAGS)
LDLIBS += $(MPI_LIBS)
endif

DATA_CSV := $(sort $(wildcard data/*.csv))
CORE_SRC := $(sort $(wildcard core/*.c))
CORE_CXX_SRC := $(sort $(wildcard core/*.cpp))
HW_SRC := $(sort $(wildcard hal/*.c sim/*.c))
HW_CXX_SRC := $(sort $(wildcard hal/*.cpp))
FIRMWARE_SRC := $(filter-out firmware/main.c,$(sort $(wildcard firmware/*.c)))
FAKE_SRC := $(sort $(wildcard tests/fakes/*.c))
CORE_TEST_SRC := $(sort $(wildcard tests/core/test_*.c))
RIG_TEST_SRC := $(sort $(wildcard tests/hal/test_*.c tests/sim/test_*.c tests/firmware/test_*.c))
BENCH_SRC := $(sort $(wildcard bench/bench_*.c))

CORE_OBJ := $(CORE_SRC:%.c=$(BUILD)/%.o) $(CORE_CXX_SRC:%.cpp=$(BUILD)/%.o) \
	$(BUILD)/gen/data_tables.o
HW_OBJ := $(HW_SRC:%.c=$(BUILD)/%.o) $(HW_CXX_SRC:%.cpp=$(BUILD)/%.o)
FIRMWARE_OBJ := $(FIRMWARE_SRC:%.c=$(BUILD)/%.o)
FAKE_OBJ := $(FAKE_SRC:%.c=$(BUILD)/%.o)
CORE_LIB := $(BUILD)/libpearlcore.a
HW_LIB := $(BUILD)/libpearlhw.a
FIRMWARE_LIB := $(BUILD)/libpearlfw.a
CORE_TEST_BIN := $(patsubst tests/core/%.c,$(BUILD)/tests/%,$(CORE_TEST_SRC))
RIG_TEST_BIN := $(foreach t,$(RIG_TEST_SRC),$(BUILD)/tests/$(basename $(notdir $(t))))
BENCH_BIN := $(BENCH_SRC:bench/%.c=$(BUILD)/bench/%)
PEARLRIG := $(BUILD)/pearlrig

.PHONY: all deps test test-run run run-main bench bench-run chart chart-grade clean install tests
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
	$(CC) $(CPPFLAGS) $(CMOCKA_CFLAGS) $(CFLAGS) -c $< -o $@

# The fitter's and the renderer's inner loops at -O3: vectorised where -O2 leaves them scalar,
# and without -ffast-math nothing is reassociated, so the values are -O2's (bench_grade's
# BENCH_GRADE_DIGEST lines are the same); `make HOT_OPTFLAGS=` leaves them at OPTFLAGS. With
# -fno-math-errno: sqrt and sqrtf inline, without errno's branch, and in vectorised loops (the
# same values, correctly rounded either way; none of these files reads errno after a math
# call — pearl_fit_options.c reads strtod's, and is not among them).
HOT_OPTFLAGS ?= -O3
HOT_OBJS := $(patsubst core/%.c,$(BUILD)/core/%.o,$(filter-out core/pearl_fit_options.c,\
	$(wildcard core/pearl_fit*.c))) $(BUILD)/core/render.o $(BUILD)/core/render_geometry.o \
	$(BUILD)/core/levenberg_marquardt.o
$(HOT_OBJS): CFLAGS += $(HOT_OPTFLAGS) -fno-math-errno

# C++ only in the shims for libraries with no C API (see docs/architecture.md).
$(BUILD)/core/%.o: core/%.cpp
	@mkdir -p $(@D)
	$(CXX) $(CPPFLAGS) $(OPENCV_CFLAGS) $(CXXFLAGS) -c $< -o $@

$(BUILD)/hal/%.o: hal/%.cpp
	@mkdir -p $(@D)
	$(CXX) $(CPPFLAGS) $(LIBCAMERA_CFLAGS) $(CXXFLAGS) -c $< -o $@

$(BUILD)/gen/data_tables.o: $(BUILD)/gen/data_tables.c
	$(CC) $(CPPFLAGS) $(CFLAGS) -c $< -o $@

$(CORE_LIB): $(CORE_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(HW_LIB): $(HW_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(FIRMWARE_LIB): $(FIRMWARE_OBJ)
	@rm -f $@
	ar rcs $@ $^

$(PEARLRIG): $(BUILD)/firmware/main.o $(FIRMWARE_LIB) $(HW_LIB) $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(LDLIBS) -o $@

$(BUILD)/tests/%.o: tests/core/%.c
	@mkdir -p $(@D)
	$(CC) $(CPPFLAGS) $(CMOCKA_CFLAGS) $(CFLAGS) -c $< -o $@

$(CORE_TEST_BIN): $(BUILD)/tests/%: $(BUILD)/tests/%.o $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(TEST_LDLIBS) -o $@

# tests/{hal,sim,firmware}/test_x.c -> build/tests/test_x, with every layer and the fakes
define rig_test
$(BUILD)/tests/$(basename $(notdir $(1))): $(BUILD)/$(1:.c=.o) $(FAKE_OBJ) $(FIRMWARE_LIB) $(HW_LIB) $(CORE_LIB)
	$$(CXX) $$(LDFLAGS) $$^ $$(TEST_LDLIBS) -o $$@
endef
$(foreach t,$(RIG_TEST_SRC),$(eval $(call rig_test,$(t))))

$(BUILD)/bench/%.o: bench/%.c
	@mkdir -p $(@D)
	$(CC) $(CPPFLAGS) $(CFLAGS) -Ibench -c $< -o $@

$(BUILD)/bench/%: $(BUILD)/bench/%.o $(FIRMWARE_LIB) $(HW_LIB) $(CORE_LIB)
	$(CXX) $(LDFLAGS) $^ $(LDLIBS) -o $@

tests: $(PEARLRIG) $(CORE_TEST_BIN) $(RIG_TEST_BIN)

# The MPI build beside this one ($(BUILD)/mpi/pearlrig, its own objects, no sanitizers: Open
# MPI's own allocations are not ours to check), for tests/cli/test_optimize.sh.
ifneq ($(MPI),1)
HAVE_MPICC := $(shell command -v mpicc 2>/dev/null)
.PHONY: mpi test-mpi
mpi:
	@$(MAKE) --no-print-directory MPI=1 SAN= BUILD=$(BUILD)/mpi $(BUILD)/mpi/pearlrig
tests: $(if $(HAVE_MPICC),mpi)
test-mpi: deps $(PEARLRIG) mpi
	PEARLRIG=$(PEARLRIG) sh tests/cli/test_optimize.sh
endif

test: deps
	@$(MAKE) --no-print-directory test-run

test-run: tests
	@sh tests/run.sh $(BUILD)

run: deps
	@$(MAKE) --no-print-directory run-main

run-main: $(PEARLRIG)
	$(PEARLRIG) inspect --rig config/sim.ini --count 20

bench: deps
	@$(MAKE) --no-print-directory bench-run

# (and the grader again on JPEG frames, as real photos come: their compression error's path;
# the grader's first run also with its roughness searches by BOBYQA in place of the default
# Levenberg-Marquardt, pearl by pearl)
bench-run: $(PEARLRIG) $(BENCH_BIN)
	@for b in $(BENCH_BIN); do BENCH_GRADE_COMPARE=roughness_gauss_newton=0 $$b || exit 1; done
	@$(BUILD)/bench/bench_grade 10 jpeg85

# The speed-accuracy charts (issue 4): measures (minutes; converged tables cached in
# $(BUILD)/chart/cache), then draws docs/speed-accuracy-{render,blur}.png. Not part of test.
chart: $(PEARLRIG) $(BUILD)/bench/chart
	$(BUILD)/bench/chart --out $(BUILD)/chart
	gnuplot -e "dat='$(BUILD)/chart'; outdir='docs'" tools/chart.gp

# The grader's speed against its accuracy (issue 6): bench_grade under each change of the
# fitter's options in tools/chart-grade.sh (about 10 minutes a 40 pearls' setting row on
# this machine), then docs/speed-accuracy-grade.png. Not part of test.
chart-grade: $(BUILD)/bench/bench_grade
	sh tools/chart-grade.sh $(BUILD)/bench/bench_grade $(BUILD)/chart $(or $(CHART_GRADE_COUNT),40) \
		$(or $(CHART_GRADE_SEED),77)
	gnuplot -e "dat='$(BUILD)/chart'; outdir='docs'" tools/chart-grade.gp

install: $(PEARLRIG)
	install -D -m 0755 $(PEARLRIG) $(DESTDIR)$(PREFIX)/bin/pearlrig
	@mkdir -p $(DESTDIR)$(PREFIX)/lib/systemd/system
	sed -e 's|@BINDIR@|$(PREFIX)/bin|g' -e 's|@PREFIX@|$(PREFIX)|g' config/pearlrig.service \
		> $(DESTDIR)$(PREFIX)/lib/systemd/system/pearlrig.service
	install -d $(DESTDIR)$(PREFIX)/share/pearlrig
	install -m 0644 config/sim.ini config/rig-example.ini config/grades.ini $(DESTDIR)$(PREFIX)/share/pearlrig/

clean:
	rm -rf build

-include $(CORE_OBJ:.o=.d) $(HW_OBJ:.o=.d) $(FIRMWARE_OBJ:.o=.d) $(FAKE_OBJ:.o=.d) \
	$(BUILD)/firmware/main.d $(CORE_TEST_BIN:=.d) $(BENCH_BIN:=.d) \
	$(RIG_TEST_SRC:%.c=$(BUILD)/%.d)
