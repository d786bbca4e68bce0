/* Placing a pearl into a photo: alpha "over" (replace, keep, average, clipping) and the soft
 * contact shadow (where it falls, how dark, symmetry). Run under ASan too (make SAN=1). */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include "test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "composite.h"
#include "image.h"

#define GUARD 4096 /* floats either side of a guarded photo */
#define GUARD_VALUE -12345.0f

/* A photo whose pixels sit inside a larger buffer filled with GUARD_VALUE either side, so a
 * write outside the photo shows even without a sanitizer. */
struct guarded {
	float *buffer;
	size_t n; /* floats of the photo itself */
	struct image photo;
};

static void guarded_init(struct guarded *g, int width, int height, float value)
{
	g->n = (size_t)width * height * 3;
	g->buffer = malloc((g->n + 2 * GUARD) * sizeof(float));
	assert_non_null(g->buffer);
	for (size_t i = 0; i < g->n + 2 * GUARD; i++)
		g->buffer[i] = GUARD_VALUE;
	g->photo.width = width;
	g->photo.height = height;
	g->photo.channels = 3;
	g->photo.pixels = g->buffer + GUARD;
	for (size_t i = 0; i < g->n; i++)
		g->photo.pixels[i] = value;
}

static void assert_guards_intact(const struct guarded *g)
{
	for (size_t i = 0; i < GUARD; i++) {
		if (g->buffer[i] != GUARD_VALUE || g->buffer[GUARD + g->n + i] != GUARD_VALUE)
			fail_msg("memory outside the photo was written (guard float %zu)", i);
	}
}

static void guarded_free(struct guarded *g)
{
	free(g->buffer);
	g->buffer = NULL;
}

/* An RGBA pearl of uniform colour (r, g, b) and alpha a. */
static void make_pearl(struct image *pearl, int width, int height, float r, float g, float b,
		       float a)
{
	assert_int_equal(image_init(pearl, width, height, 4), 0);
	for (int y = 0; y < height; y++) {
		for (int x = 0; x < width; x++) {
			float *p = image_at(pearl, x, y);

			p[0] = r;
			p[1] = g;
			p[2] = b;
			p[3] = a;
		}
	}
}

/* A photo whose every pixel is different: (x, y) has RGB (0.01 x, 0.01 y, 0.5). */
static void make_gradient(struct image *photo, int width, int height)
{
	assert_int_equal(image_init(photo, width, height, 3), 0);
	for (int y = 0; y < height; y++) {
		for (int x = 0; x < width; x++) {
			float *p = image_at(photo, x, y);

			p[0] = 0.01f * (float)x;
			p[1] = 0.01f * (float)y;
			p[2] = 0.5f;
		}
	}
}

static int inside(int x, int y, int x0, int y0, int w, int h)
{
	return x >= x0 && x < x0 + w && y >= y0 && y < y0 + h;
}

/* --- composite_over ---------------------------------------------------------------------- */

static void test_over_alpha_one_replaces_times_exposure(void **state)
{
	struct image photo, pearl;

	(void)state;
	make_gradient(&photo, 20, 16);
	make_pearl(&pearl, 5, 4, 0.2f, 0.4f, 0.6f, 1.0f);
	composite_over(&photo, &pearl, 3, 7, 1.5);
	for (int y = 0; y < photo.height; y++) {
		for (int x = 0; x < photo.width; x++) {
			const float *p = image_at(&photo, x, y);

			if (inside(x, y, 3, 7, 5, 4)) {
				assert_double_equal(p[0], 0.3, 1e-6);
				assert_double_equal(p[1], 0.6, 1e-6);
				assert_double_equal(p[2], 0.9, 1e-6);
			} else {
				assert_true(p[0] == 0.01f * (float)x && p[1] == 0.01f * (float)y &&
					    p[2] == 0.5f);
			}
		}
	}
	image_free(&pearl);
	image_free(&photo);
}

static void test_over_alpha_zero_leaves_photo(void **state)
{
	struct image photo, before, pearl;

	(void)state;
	make_gradient(&photo, 20, 16);
	make_gradient(&before, 20, 16);
	make_pearl(&pearl, 8, 8, 1.0f, 1.0f, 1.0f, 0.0f);
	composite_over(&photo, &pearl, 4, 4, 1.0);
	assert_memory_equal(photo.pixels, before.pixels, sizeof(float) * 20 * 16 * 3);
	image_free(&pearl);
	image_free(&before);
	image_free(&photo);
}

static void test_over_alpha_half_averages(void **state)
{
	struct image photo, pearl;

	(void)state;
	make_gradient(&photo, 20, 16);
	make_pearl(&pearl, 6, 5, 0.8f, 0.2f, 0.1f, 0.5f);
	composite_over(&photo, &pearl, 10, 2, 2.0);
	for (int y = 2; y < 7; y++) {
		for (int x = 10; x < 16; x++) {
			const float *p = image_at(&photo, x, y);

			assert_double_equal(p[0], 0.5 * 1.6 + 0.5 * 0.01 * x, 1e-6);
			assert_double_equal(p[1], 0.5 * 0.4 + 0.5 * 0.01 * y, 1e-6);
			assert_double_equal(p[2], 0.5 * 0.2 + 0.5 * 0.5, 1e-6);
		}
	}
	image_free(&pearl);
	image_free(&photo);
}

/* Placement partly outside on each side and at each corner: only the overlap changes and
 * nothing outside the photo's pixels is written. */
static void test_over_partly_outside_is_clipped(void **state)
{
	static const int at[][2] = { { -3, 4 }, { 17, 4 }, { 6, -2 }, { 6, 14 },
				     { -3, -2 }, { 17, 14 }, { -3, 13 }, { 18, -1 } };
	const int w = 20, h = 16, pw = 6, ph = 5;
	struct image pearl;

	(void)state;
	make_pearl(&pearl, pw, ph, 0.25f, 0.5f, 0.75f, 1.0f);
	for (size_t i = 0; i < sizeof(at) / sizeof(at[0]); i++) {
		struct guarded g;
		int changed = 0;

		guarded_init(&g, w, h, 0.125f);
		composite_over(&g.photo, &pearl, at[i][0], at[i][1], 1.0);
		assert_guards_intact(&g);
		for (int y = 0; y < h; y++) {
			for (int x = 0; x < w; x++) {
				const float *p = image_at(&g.photo, x, y);

				if (inside(x, y, at[i][0], at[i][1], pw, ph)) {
					assert_true(p[0] == 0.25f && p[1] == 0.5f && p[2] == 0.75f);
					changed++;
				} else {
					assert_true(p[0] == 0.125f && p[1] == 0.125f && p[2] == 0.125f);
				}
			}
		}
		assert_true(changed > 0 && changed < pw * ph);
		guarded_free(&g);
	}
	image_free(&pearl);
}

static void test_over_wholly_outside_changes_nothing(void **state)
{
	static const int at[][2] = { { -6, 0 }, { 20, 0 }, { 0, -5 }, { 0, 16 }, { -100, -100 },
				     { 1000, 1000 }, { -1000000, 5 }, { 5, 1000000 } };
	const int w = 20, h = 16;
	struct image pearl;

	(void)state;
	make_pearl(&pearl, 6, 5, 0.9f, 0.9f, 0.9f, 1.0f);
	for (size_t i = 0; i < sizeof(at) / sizeof(at[0]); i++) {
		struct guarded g;

		guarded_init(&g, w, h, 0.125f);
		composite_over(&g.photo, &pearl, at[i][0], at[i][1], 1.0);
		assert_guards_intact(&g);
		for (size_t k = 0; k < g.n; k++)
			assert_true(g.photo.pixels[k] == 0.125f);
		guarded_free(&g);
	}
	image_free(&pearl);
}

/* A pearl larger than the photo, covering it entirely. */
static void test_over_pearl_larger_than_photo(void **state)
{
	struct image pearl;
	struct guarded g;

	(void)state;
	make_pearl(&pearl, 30, 30, 0.25f, 0.5f, 0.75f, 1.0f);
	guarded_init(&g, 10, 8, 0.125f);
	composite_over(&g.photo, &pearl, -7, -9, 1.0);
	assert_guards_intact(&g);
	for (size_t k = 0; k < g.n; k += 3)
		assert_true(g.photo.pixels[k] == 0.25f && g.photo.pixels[k + 1] == 0.5f &&
			    g.photo.pixels[k + 2] == 0.75f);
	guarded_free(&g);
	image_free(&pearl);
}

/* --- composite_contact_shadow ------------------------------------------------------------ */

static void test_shadow_only_below_centre(void **state)
{
	const double cx = 40, cy = 30, d = 24;
	struct guarded g;
	int darkened = 0;

	(void)state;
	guarded_init(&g, 80, 70, 0.5f);
	composite_contact_shadow(&g.photo, cx, cy, d, 0.55);
	assert_guards_intact(&g);
	for (int y = 0; y < g.photo.height; y++) {
		for (int x = 0; x < g.photo.width; x++) {
			const float *p = image_at(&g.photo, x, y);

			if (y + 0.5 < cy)
				assert_true(p[0] == 0.5f && p[1] == 0.5f && p[2] == 0.5f);
			else if (p[0] < 0.5f)
				darkened++;
		}
	}
	assert_true(darkened > 0);
	/* darkest near the contact point 0.45 D below the centre */
	assert_true(image_at(&g.photo, 40, (int)(cy + 0.45 * d))[0] < 0.5f * (1 - 0.5));
	guarded_free(&g);
}

static void test_shadow_never_below_one_minus_opacity(void **state)
{
	static const double opacity[] = { 0.25, 0.55, 1.0 };
	struct image photo, before;

	(void)state;
	for (size_t i = 0; i < sizeof(opacity) / sizeof(opacity[0]); i++) {
		float darkest = 1.0f;

		make_gradient(&photo, 64, 64);
		make_gradient(&before, 64, 64);
		composite_contact_shadow(&photo, 32, 20, 30, opacity[i]);
		for (size_t k = 0; k < 64 * 64 * 3; k++) {
			float o = before.pixels[k], p = photo.pixels[k];

			assert_true(p <= o);
			assert_true(p >= (float)((1.0 - opacity[i]) * o) - 1e-6f);
			if (o > 0.0f && p / o < darkest)
				darkest = p / o;
		}
		/* the peak is reached (to within the pixel grid) */
		assert_double_equal(darkest, 1.0 - opacity[i], 0.02);
		image_free(&before);
		image_free(&photo);
	}
}

/* Mirror pixels x and 2 cx - 1 - x (pixel centres x + 0.5) get the same shadow. */
static void test_shadow_symmetric_about_cx(void **state)
{
	static const double diameter[] = { 20, 24, 33 };
	const int w = 100, h = 80;
	const double cx = 50, cy = 20;

	char msg[200] = "";

	(void)state;
	for (size_t i = 0; i < sizeof(diameter) / sizeof(diameter[0]) && !msg[0]; i++) {
		struct guarded g;

		guarded_init(&g, w, h, 1.0f);
		composite_contact_shadow(&g.photo, cx, cy, diameter[i], 0.55);
		assert_guards_intact(&g);
		for (int y = 0; y < h && !msg[0]; y++) {
			for (int x = 0; x < w && !msg[0]; x++) {
				int m = 2 * (int)cx - 1 - x;
				float a = image_at(&g.photo, x, y)[0];
				float b = image_at(&g.photo, m, y)[0];

				if (a != b)
					snprintf(msg, sizeof(msg), "D = %g: pixel (%d, %d) = %.9g but its "
						 "mirror (%d, %d) = %.9g", diameter[i], x, y, a, m, y, b);
			}
		}
		guarded_free(&g);
	}
	if (msg[0])
		fail_msg("%s", msg);
}

static void test_shadow_opacity_zero_changes_nothing(void **state)
{
	struct image photo, before;

	(void)state;
	make_gradient(&photo, 50, 50);
	make_gradient(&before, 50, 50);
	composite_contact_shadow(&photo, 25, 15, 30, 0.0);
	assert_memory_equal(photo.pixels, before.pixels, sizeof(float) * 50 * 50 * 3);
	image_free(&before);
	image_free(&photo);
}

/* A shadow centred partly or wholly outside the photo touches nothing outside it. */
static void test_shadow_outside_is_clipped(void **state)
{
	static const double at[][2] = { { -5, 10 }, { 45, 10 }, { 20, 38 }, { 20, -30 },
					{ -500, -500 }, { 500, 500 }, { -500, 10 }, { 20, 500 } };

	(void)state;
	for (size_t i = 0; i < sizeof(at) / sizeof(at[0]); i++) {
		struct guarded g;

		guarded_init(&g, 40, 40, 1.0f);
		composite_contact_shadow(&g.photo, at[i][0], at[i][1], 30, 1.0);
		assert_guards_intact(&g);
		guarded_free(&g);
	}
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_over_alpha_one_replaces_times_exposure),
		cmocka_unit_test(test_over_alpha_zero_leaves_photo),
		cmocka_unit_test(test_over_alpha_half_averages),
		cmocka_unit_test(test_over_partly_outside_is_clipped),
		cmocka_unit_test(test_over_wholly_outside_changes_nothing),
		cmocka_unit_test(test_over_pearl_larger_than_photo),
		cmocka_unit_test(test_shadow_only_below_centre),
		cmocka_unit_test(test_shadow_never_below_one_minus_opacity),
		cmocka_unit_test(test_shadow_symmetric_about_cx),
		cmocka_unit_test(test_shadow_opacity_zero_changes_nothing),
		cmocka_unit_test(test_shadow_outside_is_clipped),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
