/* The libgpiod lights and feeder backends against the link-time fake (tests/fakes/fake_gpiod.c).
 * The fake records PHYSICAL line levels: an active-low line that is on reads 0 there. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <errno.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#include "backends.h"
#include "../fakes/fake_gpiod.h"
#include "hal.h"

#define CHIP0_LINES 32
#define CHIP1_LINES 8

static int chip0, chip1;

static int setup(void **state)
{
	(void)state;
	fake_gpiod_reset();
	chip0 = fake_gpiod_add_chip("gpiochip0", "pinctrl-bcm2711", CHIP0_LINES);
	chip1 = fake_gpiod_add_chip("gpiochip1", "rig-expander", CHIP1_LINES);
	return 0;
}

static int teardown(void **state)
{
	(void)state;
	fake_gpiod_reset();
	return 0;
}

static int64_t now_ms(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000 + ts.tv_nsec / 1000000;
}

/* three active-high channels on lines 3, 4, 5 of gpiochip0 */
static struct lights_config lights_cfg(const char *chip)
{
	struct lights_config cfg = {
		.driver = "gpiod",
		.consumer = "pearlrig-test",
		.channel_count = 3,
		.offsets = { 3, 4, 5 },
	};

	snprintf(cfg.chip, sizeof(cfg.chip), "%s", chip);
	return cfg;
}

static int lights_open(struct lights *l, const struct lights_config *cfg)
{
	memset(l, 0, sizeof(*l));
	l->ops = &lights_gpiod_ops;
	return l->ops->open(l, cfg, NULL);
}

static void assert_levels(int chip, const unsigned *offsets, const int *levels, int n)
{
	for (int i = 0; i < n; i++) {
		int level = fake_gpiod_line(chip, offsets[i]).level;

		if (level != levels[i])
			fail_msg("line %u: physical level %d, expected %d", offsets[i], level,
				 levels[i]);
	}
}

static void assert_nothing_held(void)
{
	struct fake_gpiod_stats st = fake_gpiod_stats();

	assert_int_equal(st.lines_held, 0);
	assert_int_equal(st.chips_held, 0);
	assert_int_equal(st.chip_opens, st.chip_closes);
}

static void assert_error_has(const char *error, const char *part)
{
	if (!strstr(error, part))
		fail_msg("error \"%s\" does not contain \"%s\"", error, part);
}

/* ---- lights: opening --------------------------------------------------------------------- */

static void check_opened(const struct lights_config *cfg, int chip)
{
	struct lights l;
	static const int off[3] = { 0, 0, 0 };

	assert_int_equal(lights_open(&l, cfg), 0);
	assert_int_equal(l.channel_count, 3);
	for (int c = 0; c < 3; c++) {
		struct fake_gpiod_line_info li = fake_gpiod_line(chip, cfg->offsets[c]);

		assert_true(li.requested);
		assert_true(li.output);
		assert_false(li.active_low);
		assert_string_equal(li.consumer, "pearlrig-test");
	}
	assert_levels(chip, cfg->offsets, off, 3);
	/* all channels in one bulk request, on one chip handle */
	assert_int_equal(fake_gpiod_stats().requests, 1);
	assert_int_equal(fake_gpiod_stats().chips_held, 1);
	l.ops->close(&l);
	assert_nothing_held();
}

static void test_lights_open_by_name(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");

	(void)state;
	check_opened(&cfg, chip0);
}

static void test_lights_open_by_path(void **state)
{
	struct lights_config cfg = lights_cfg("/dev/gpiochip1");

	(void)state;
	check_opened(&cfg, chip1);
}

static void test_lights_open_by_label(void **state)
{
	struct lights_config cfg = lights_cfg("rig-expander");

	(void)state;
	check_opened(&cfg, chip1);
}

static void test_lights_open_by_number(void **state)
{
	struct lights_config cfg = lights_cfg("1");

	(void)state;
	check_opened(&cfg, chip1);
}

static void test_lights_default_consumer(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	cfg.consumer[0] = '\0';
	assert_int_equal(lights_open(&l, &cfg), 0);
	assert_string_equal(fake_gpiod_line(chip0, 3).consumer, "pearlrig");
	l.ops->close(&l);
}

/* ---- lights: values ----------------------------------------------------------------------- */

static void test_lights_active_low_inverted(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	static const double all_on[3] = { 1, 1, 1 };
	static const double first_on[3] = { 1, 0, 0 };
	double got[3];
	struct lights l;

	(void)state;
	cfg.active_low[1] = true;
	assert_int_equal(lights_open(&l, &cfg), 0);
	assert_true(fake_gpiod_line(chip0, 4).active_low);
	assert_false(fake_gpiod_line(chip0, 3).active_low);
	/* off: the active-low line is driven high */
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 1, 0 }, 3);
	/* lines with different flags need separate requests */
	assert_int_equal(fake_gpiod_stats().requests, 2);

	assert_int_equal(l.ops->set(&l, all_on), 0);
	assert_levels(chip0, cfg.offsets, (const int[]){ 1, 0, 1 }, 3);
	assert_int_equal(l.ops->get(&l, got), 0);
	for (int c = 0; c < 3; c++)
		assert_true(got[c] == 1.0);

	assert_int_equal(l.ops->set(&l, first_on), 0);
	assert_levels(chip0, cfg.offsets, (const int[]){ 1, 1, 0 }, 3);
	assert_int_equal(l.ops->get(&l, got), 0);
	assert_true(got[0] == 1.0 && got[1] == 0.0 && got[2] == 0.0);
	l.ops->close(&l);
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 1, 0 }, 3);
}

static void test_lights_set_get_round_trip(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	/* no PWM on a plain GPIO line: any power above 0 is fully on */
	static const double power[3] = { 0.0, 0.25, 1.0 };
	double got[3] = { -1, -1, -1 };
	unsigned changes;
	struct lights l;

	(void)state;
	assert_int_equal(lights_open(&l, &cfg), 0);
	assert_int_equal(l.ops->set(&l, power), 0);
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 1, 1 }, 3);
	assert_int_equal(l.ops->get(&l, got), 0);
	assert_true(got[0] == 0.0 && got[1] == 1.0 && got[2] == 1.0);
	/* setting the same pattern again changes no line */
	changes = fake_gpiod_line(chip0, 4).changes;
	assert_int_equal(l.ops->set(&l, power), 0);
	assert_int_equal(fake_gpiod_line(chip0, 4).changes, changes);
	l.ops->close(&l);
}

/* ---- lights: closing ---------------------------------------------------------------------- */

static void test_lights_close_switches_off_and_releases(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	static const double all_on[3] = { 1, 1, 1 };
	struct lights l;
	struct fake_gpiod_stats st;

	(void)state;
	cfg.active_low[2] = true;
	assert_int_equal(lights_open(&l, &cfg), 0);
	assert_int_equal(l.ops->set(&l, all_on), 0);
	assert_levels(chip0, cfg.offsets, (const int[]){ 1, 1, 0 }, 3);
	l.ops->close(&l);
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 0, 1 }, 3);
	st = fake_gpiod_stats();
	assert_int_equal(st.lines_released, 3); /* released by the backend, not by the chip close */
	assert_int_equal(st.released_by_close, 0);
	assert_int_equal(st.chip_closes, 1);
	assert_nothing_held();
	assert_null(l.priv);

	l.ops->close(&l); /* idempotent */
	assert_int_equal(fake_gpiod_stats().chip_closes, 1);
}

static void test_lights_close_never_opened(void **state)
{
	struct lights l;

	(void)state;
	memset(&l, 0, sizeof(l));
	l.ops = &lights_gpiod_ops;
	l.ops->close(&l);
	assert_int_equal(fake_gpiod_stats().chip_closes, 0);
}

/* ---- lights: errors ----------------------------------------------------------------------- */

/* hal_lights_open's contract: a failed open is followed by close */
static int lights_open_failing(struct lights *l, const struct lights_config *cfg)
{
	int ret = lights_open(l, cfg);

	assert_true(ret < 0);
	assert_true(l->error[0] != '\0');
	l->ops->close(l);
	assert_nothing_held();
	return ret;
}

static void test_lights_busy_line(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	cfg.offsets[1] = 17;
	fake_gpiod_set_busy(chip0, 17, "xyz");
	assert_int_equal(lights_open_failing(&l, &cfg), -EBUSY);
	assert_error_has(l.error, "line 17 of gpiochip0");
	assert_error_has(l.error, "busy");
	assert_error_has(l.error, "'xyz'");
	assert_error_has(l.error, "lights channel 1");
	assert_false(fake_gpiod_line(chip0, 3).requested);
	assert_int_equal(fake_gpiod_line(chip0, 3).level, 0);
}

/* the active-high bulk is requested (and driven off) before the active-low one fails */
static void test_lights_busy_second_request(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	cfg.active_low[2] = true;
	fake_gpiod_set_busy(chip0, 5, "other-rig");
	assert_int_equal(lights_open_failing(&l, &cfg), -EBUSY);
	assert_error_has(l.error, "line 5 of gpiochip0");
	assert_error_has(l.error, "'other-rig'");
	assert_int_equal(fake_gpiod_stats().requests, 1);
	assert_int_equal(fake_gpiod_stats().lines_released, 2);
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 0 }, 2);
}

static void test_lights_busy_without_consumer(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	fake_gpiod_set_busy(chip0, 4, "");
	assert_int_equal(lights_open_failing(&l, &cfg), -EBUSY);
	assert_error_has(l.error, "line 4 of gpiochip0");
	assert_error_has(l.error, "busy");
}

static void test_lights_unknown_chip(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip9");
	struct lights l;

	(void)state;
	assert_int_equal(lights_open_failing(&l, &cfg), -ENOENT);
	assert_error_has(l.error, "gpio chip 'gpiochip9' not found");
	assert_int_equal(fake_gpiod_stats().chip_opens, 0);
}

static void test_lights_no_chip_configured(void **state)
{
	struct lights_config cfg = lights_cfg("");
	struct lights l;

	(void)state;
	assert_int_equal(lights_open_failing(&l, &cfg), -EINVAL);
	assert_error_has(l.error, "no gpio chip");
}

static void test_lights_chip_permission(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	fake_gpiod_chip_open_error(chip0, EACCES);
	assert_int_equal(lights_open_failing(&l, &cfg), -EACCES);
	assert_error_has(l.error, "'gpiochip0'");
	assert_error_has(l.error, "gpio group");
}

static void test_lights_offset_out_of_range(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip1");
	struct lights l;

	(void)state;
	cfg.offsets[2] = CHIP1_LINES; /* one past the last line */
	assert_int_equal(lights_open_failing(&l, &cfg), -EINVAL);
	assert_error_has(l.error, "line 8 of gpiochip1");
	assert_error_has(l.error, "out of range");
	assert_error_has(l.error, "8 lines");
	assert_int_equal(fake_gpiod_stats().requests, 0);
}

static void test_lights_duplicate_offset(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	cfg.offsets[2] = 3;
	assert_int_equal(lights_open_failing(&l, &cfg), -EINVAL);
	assert_error_has(l.error, "channels 0 and 2");
	assert_error_has(l.error, "line 3");
}

static void test_lights_bad_channel_count(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	cfg.channel_count = 0;
	assert_int_equal(lights_open_failing(&l, &cfg), -EINVAL);
	cfg.channel_count = HAL_MAX_CHANNELS + 1;
	assert_int_equal(lights_open_failing(&l, &cfg), -EINVAL);
	assert_int_equal(fake_gpiod_stats().chip_opens, 0);
}

static void test_lights_request_fails(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	fake_gpiod_fail_next(FAKE_GPIOD_REQUEST, EIO);
	assert_int_equal(lights_open_failing(&l, &cfg), -EIO);
	assert_error_has(l.error, "gpiochip0");
}

/* a failed write leaves the bank off, not half set */
static void test_lights_set_error_leaves_off(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	static const double on[3] = { 1, 1, 1 };
	static const double some[3] = { 0, 1, 0 };
	struct lights l;

	(void)state;
	cfg.active_low[0] = true;
	assert_int_equal(lights_open(&l, &cfg), 0);
	assert_int_equal(l.ops->set(&l, some), 0);
	fake_gpiod_fail_next(FAKE_GPIOD_SET_VALUE, EIO);
	assert_int_equal(l.ops->set(&l, on), -EIO);
	assert_error_has(l.error, "gpiochip0");
	assert_levels(chip0, cfg.offsets, (const int[]){ 1, 0, 0 }, 3);
	l.ops->close(&l);
	assert_nothing_held();
}

static void test_lights_get_error(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	double got[3];
	struct lights l;

	(void)state;
	assert_int_equal(lights_open(&l, &cfg), 0);
	fake_gpiod_fail_next(FAKE_GPIOD_GET_VALUE, EIO);
	assert_int_equal(l.ops->get(&l, got), -EIO);
	assert_error_has(l.error, "cannot read");
	l.ops->close(&l);
}

/* ---- feeder ------------------------------------------------------------------------------- */

#define PRESENT 10

static const unsigned bin_lines[3] = { 20, 21, 22 };

static struct feeder_config feeder_cfg(void)
{
	struct feeder_config cfg = {
		.driver = "gpiod",
		.chip = "gpiochip0",
		.consumer = "pearlrig-test",
		.present_offset = PRESENT,
		.bin_count = 3,
		.bin_offsets = { 20, 21, 22 },
	};

	return cfg;
}

static int feeder_open(struct feeder *f, const struct feeder_config *cfg)
{
	memset(f, 0, sizeof(*f));
	f->ops = &feeder_gpiod_ops;
	return f->ops->open(f, cfg, NULL);
}

static void test_feeder_open_close(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	struct fake_gpiod_line_info li;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	assert_int_equal(f.bin_count, 3);
	li = fake_gpiod_line(chip0, PRESENT);
	assert_true(li.requested && li.events && !li.output);
	assert_string_equal(li.consumer, "pearlrig-test");
	for (int b = 0; b < 3; b++) {
		li = fake_gpiod_line(chip0, bin_lines[b]);
		assert_true(li.requested && li.output);
		assert_int_equal(li.level, 0);
	}
	f.ops->close(&f);
	assert_int_equal(fake_gpiod_stats().lines_released, 4);
	assert_nothing_held();
	f.ops->close(&f); /* idempotent */
	assert_int_equal(fake_gpiod_stats().chip_closes, 1);
}

static void test_feeder_next_present(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id = 0, id2 = 0;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	fake_gpiod_set_input(chip0, PRESENT, 1);
	assert_int_equal(f.ops->next(&f, &id, 100), 0);
	/* the same pearl still in place is not a new one */
	assert_int_equal(f.ops->next(&f, &id2, 20), -ETIMEDOUT);
	fake_gpiod_set_input(chip0, PRESENT, 0);
	fake_gpiod_set_input(chip0, PRESENT, 1);
	assert_int_equal(f.ops->next(&f, &id2, 100), 0);
	assert_true(id2 > id);
	f.ops->close(&f);
	assert_nothing_held();
}

/* a pearl already in place at open counts once */
static void test_feeder_present_at_open(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id;

	(void)state;
	fake_gpiod_set_input(chip0, PRESENT, 1);
	assert_int_equal(feeder_open(&f, &cfg), 0);
	assert_int_equal(f.ops->next(&f, &id, 0), 0);
	assert_int_equal(f.ops->next(&f, &id, 0), -ETIMEDOUT);
	f.ops->close(&f);
}

/* a pearl that passes between two calls is still counted, from its edge */
static void test_feeder_short_pulse(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	fake_gpiod_set_input(chip0, PRESENT, 1);
	fake_gpiod_set_input(chip0, PRESENT, 0);
	assert_int_equal(f.ops->next(&f, &id, 0), 0);
	assert_int_equal(f.ops->next(&f, &id, 0), -ETIMEDOUT);
	f.ops->close(&f);
}

static void test_feeder_timeout(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id;
	int64_t t0, dt;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	t0 = now_ms();
	assert_int_equal(f.ops->next(&f, &id, 40), -ETIMEDOUT);
	dt = now_ms() - t0;
	if (dt < 39 || dt > 400)
		fail_msg("next() with a 40 ms timeout returned after %lld ms", (long long)dt);
	f.ops->close(&f);
}

static void test_feeder_arrives_during_wait(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id;
	int64_t t0, dt;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	fake_gpiod_schedule_input(chip0, PRESENT, 1, 30);
	t0 = now_ms();
	assert_int_equal(f.ops->next(&f, &id, 2000), 0);
	dt = now_ms() - t0;
	if (dt < 25 || dt > 1000)
		fail_msg("pearl at 30 ms seen after %lld ms", (long long)dt);
	f.ops->close(&f);
}

static void test_feeder_present_active_low(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	uint64_t id;

	(void)state;
	cfg.present_active_low = true;
	fake_gpiod_set_input(chip0, PRESENT, 1); /* high = no pearl */
	assert_int_equal(feeder_open(&f, &cfg), 0);
	assert_true(fake_gpiod_line(chip0, PRESENT).active_low);
	assert_int_equal(f.ops->next(&f, &id, 10), -ETIMEDOUT);
	fake_gpiod_schedule_input(chip0, PRESENT, 0, 10);
	assert_int_equal(f.ops->next(&f, &id, 1000), 0);
	f.ops->close(&f);
}

static void test_feeder_eject_pulses_bin(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;
	struct fake_gpiod_line_info li;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	assert_int_equal(f.ops->eject(&f, 1), 0);
	li = fake_gpiod_line(chip0, bin_lines[1]);
	assert_int_equal(li.pulses, 1);
	assert_int_equal(li.changes, 2);
	assert_int_equal(li.level, 0);
	if (li.last_pulse_ns < 45000000 || li.last_pulse_ns > 500000000)
		fail_msg("eject pulse lasted %lld ns", (long long)li.last_pulse_ns);
	assert_int_equal(fake_gpiod_line(chip0, bin_lines[0]).changes, 0);
	assert_int_equal(fake_gpiod_line(chip0, bin_lines[2]).changes, 0);
	f.ops->close(&f);
}

static void test_feeder_eject_bad_bin(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;

	(void)state;
	assert_int_equal(feeder_open(&f, &cfg), 0);
	assert_int_equal(f.ops->eject(&f, 3), -EINVAL);
	assert_error_has(f.error, "bin 3");
	assert_int_equal(f.ops->eject(&f, -1), -EINVAL);
	for (int b = 0; b < 3; b++)
		assert_int_equal(fake_gpiod_line(chip0, bin_lines[b]).changes, 0);
	f.ops->close(&f);
}

static void test_feeder_busy_present(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;

	(void)state;
	fake_gpiod_set_busy(chip0, PRESENT, "gpiomon");
	assert_int_equal(feeder_open(&f, &cfg), -EBUSY);
	assert_error_has(f.error, "line 10 of gpiochip0");
	assert_error_has(f.error, "'gpiomon'");
	f.ops->close(&f);
	assert_nothing_held();
}

static void test_feeder_busy_bin(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;

	(void)state;
	fake_gpiod_set_busy(chip0, bin_lines[2], "xyz");
	assert_int_equal(feeder_open(&f, &cfg), -EBUSY);
	assert_error_has(f.error, "line 22 of gpiochip0 (feeder bin 2) is busy (used by 'xyz')");
	f.ops->close(&f);
	assert_nothing_held();
}

static void test_feeder_bad_config(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;

	(void)state;
	cfg.bin_offsets[1] = PRESENT;
	assert_int_equal(feeder_open(&f, &cfg), -EINVAL);
	assert_error_has(f.error, "bin 1");
	cfg = feeder_cfg();
	cfg.present_offset = CHIP0_LINES;
	assert_int_equal(feeder_open(&f, &cfg), -EINVAL);
	assert_error_has(f.error, "out of range");
	cfg = feeder_cfg();
	snprintf(cfg.chip, sizeof(cfg.chip), "nosuchchip");
	assert_int_equal(feeder_open(&f, &cfg), -ENOENT);
	assert_error_has(f.error, "'nosuchchip'");
	f.ops->close(&f);
	assert_nothing_held();
}

/* ---- through the backend table ----------------------------------------------------------- */

static void test_hal_lights_open_picks_gpiod(void **state)
{
	struct lights_config cfg = lights_cfg("gpiochip0");
	struct lights l;

	(void)state;
	assert_ptr_equal(hal_lights_backend("gpiod"), &lights_gpiod_ops);
	assert_int_equal(hal_lights_open(&l, &cfg, NULL), 0);
	assert_ptr_equal(l.ops, &lights_gpiod_ops);
	assert_true(fake_gpiod_line(chip0, 3).requested);
	l.ops->close(&l);
	assert_nothing_held();

	/* a failed open is closed by hal_lights_open: nothing held, lights off */
	fake_gpiod_set_busy(chip0, 5, "xyz");
	assert_int_equal(hal_lights_open(&l, &cfg, NULL), -EBUSY);
	assert_error_has(l.error, "'xyz'");
	assert_nothing_held();
	assert_levels(chip0, cfg.offsets, (const int[]){ 0, 0 }, 2);
}

static void test_hal_feeder_open_picks_gpiod(void **state)
{
	struct feeder_config cfg = feeder_cfg();
	struct feeder f;

	(void)state;
	assert_int_equal(hal_feeder_open(&f, &cfg, NULL), 0);
	assert_ptr_equal(f.ops, &feeder_gpiod_ops);
	f.ops->close(&f);
	assert_nothing_held();
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test_setup_teardown(test_lights_open_by_name, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_open_by_path, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_open_by_label, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_open_by_number, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_default_consumer, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_active_low_inverted, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_set_get_round_trip, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_close_switches_off_and_releases, setup,
						teardown),
		cmocka_unit_test_setup_teardown(test_lights_close_never_opened, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_busy_line, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_busy_second_request, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_busy_without_consumer, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_unknown_chip, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_no_chip_configured, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_chip_permission, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_offset_out_of_range, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_duplicate_offset, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_bad_channel_count, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_request_fails, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_set_error_leaves_off, setup, teardown),
		cmocka_unit_test_setup_teardown(test_lights_get_error, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_open_close, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_next_present, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_present_at_open, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_short_pulse, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_timeout, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_arrives_during_wait, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_present_active_low, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_eject_pulses_bin, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_eject_bad_bin, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_busy_present, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_busy_bin, setup, teardown),
		cmocka_unit_test_setup_teardown(test_feeder_bad_config, setup, teardown),
		cmocka_unit_test_setup_teardown(test_hal_lights_open_picks_gpiod, setup, teardown),
		cmocka_unit_test_setup_teardown(test_hal_feeder_open_picks_gpiod, setup, teardown),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
