/* Vision: finding and measuring pearls in synthetic frames of known geometry. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "colour.h"
#include "nacre.h"
#include "render.h"
#include "vision.h"
#include "test_util.h"

#define W 200
#define H 160
#define BG 0.02

/* An ellipse (semi-axes a, b; major axis at angle_deg from x toward y) centred at (cx, cy), in
 * frame coordinates (pixel i spans [i, i + 1]). */
struct shape {
	double cx, cy, a, b, angle_deg;
};

static int inside(const struct shape *s, double x, double y)
{
	double th = s->angle_deg * M_PI / 180, dx = x - s->cx, dy = y - s->cy;
	double u = dx * cos(th) + dy * sin(th), v = -dx * sin(th) + dy * cos(th);

	return (u / s->a) * (u / s->a) + (v / s->b) * (v / s->b) <= 1;
}

/* Pixel coverage of the shape: 16 × 16 samples where the pixel's corners disagree. */
static double coverage(const struct shape *s, int px, int py)
{
	int k = inside(s, px, py) + inside(s, px + 1, py) + inside(s, px, py + 1) +
		inside(s, px + 1, py + 1) + inside(s, px + 0.5, py + 0.5);
	int n = 0;

	if (k == 0 || k == 5)
		return k / 5;
	for (int j = 0; j < 16; j++)
		for (int i = 0; i < 16; i++)
			n += inside(s, px + (i + 0.5) / 16, py + (j + 0.5) / 16);
	return n / 256.0;
}

static void frame_init(struct image *img, int channels)
{
	assert_int_equal(image_init(img, W, H, channels), 0);
	for (size_t i = 0; i < (size_t)W * H * channels; i++)
		img->pixels[i] = BG;
}

/* Composite the shape in colour rgb over the frame, antialiased. */
static void draw(struct image *img, const struct shape *s, const double rgb[3])
{
	for (int y = 0; y < img->height; y++) {
		for (int x = 0; x < img->width; x++) {
			double cov = coverage(s, x, y);
			float *p = image_at(img, x, y);

			for (int c = 0; c < img->channels; c++)
				p[c] = (float)(cov * rgb[c] + (1 - cov) * p[c]);
		}
	}
}

static const double grey[3] = { 0.5, 0.5, 0.5 };

static void measure(const struct image *img, struct pearl_measurement *m)
{
	struct vision_params p;

	vision_params_default(&p);
	assert_int_equal(vision_measure(img, &p, m), 0);
}

static void measure_disc(struct pearl_measurement *m, double cx, double cy, double d)
{
	struct shape s = { cx, cy, d / 2, d / 2, 0 };
	struct image img;

	frame_init(&img, 3);
	draw(&img, &s, grey);
	measure(&img, m);
	image_free(&img);
}

static void test_disc_diameter(void **state)
{
	static const double d[] = { 31.0, 60.4, 97.3, 130.8 };
	struct pearl_measurement m;

	(void)state;
	for (size_t i = 0; i < sizeof(d) / sizeof(d[0]); i++) {
		measure_disc(&m, 100.37, 80.81, d[i]);
		assert_int_equal(m.pearl_count, 1);
		assert_double_equal(m.diameter_px, d[i], 0.2);
		assert_double_equal(m.major_px, d[i], 0.2);
		assert_double_equal(m.minor_px, d[i], 0.2);
	}
}

static void test_disc_centre(void **state)
{
	struct pearl_measurement m;

	(void)state;
	for (int i = 0; i < 5; i++) {
		double cx = 60 + 17.23 * i, cy = 55 + 11.61 * i;

		measure_disc(&m, cx, cy, 70.5);
		assert_double_equal(m.centre_px[0], cx, 0.2);
		assert_double_equal(m.centre_px[1], cy, 0.2);
	}
}

static void test_disc_round(void **state)
{
	struct pearl_measurement m;

	(void)state;
	measure_disc(&m, 99.6, 80.2, 90.7);
	assert_double_equal(m.roundness, 1, 0.01);
	assert_true(m.outline_irregularity < 0.005);
	assert_true(m.asymmetry < 0.005);
	assert_int_equal(m.touches_edge, 0);
	assert_int_equal(m.shape, SHAPE_ROUND);
}

static void test_disc_noise(void **state)
{
	struct shape s = { 101.2, 78.6, 40.15, 40.15, 0 };
	struct pearl_measurement m;
	struct image img;
	unsigned seed = 12345;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, grey);
	for (size_t i = 0; i < (size_t)W * H * 3; i++) {
		seed = seed * 1103515245u + 12345u;
		img.pixels[i] += (float)(0.02 * (((seed >> 8) & 0xffff) / 65535.0 - 0.5));
	}
	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 1);
	assert_double_equal(m.diameter_px, 80.3, 0.2);
	assert_double_equal(m.centre_px[0], 101.2, 0.2);
	assert_double_equal(m.centre_px[1], 78.6, 0.2);
}

static void test_ellipse(void **state)
{
	struct shape s = { 98.4, 81.3, 45.0, 32.0, 30 };
	struct pearl_measurement m;
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, grey);
	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 1);
	assert_double_equal(m.major_px, 90.0, 0.3);
	assert_double_equal(m.minor_px, 64.0, 0.3);
	assert_double_equal(m.roundness, 64.0 / 90.0, 0.01);
	assert_double_equal(m.orientation_deg, 30, 0.5);
	assert_true(m.outline_irregularity < 0.005);
	assert_true(m.shape == SHAPE_OVAL || m.shape == SHAPE_BUTTON);
}

static void test_two_discs(void **state)
{
	struct shape s1 = { 50, 80, 30, 30, 0 }, s2 = { 150, 80, 25, 25, 0 };
	struct pearl_measurement m;
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s1, grey);
	draw(&img, &s2, grey);
	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 2);
	assert_double_equal(m.diameter_px, 60, 0.2); /* the larger one */
	assert_double_equal(m.centre_px[0], 50, 0.2);
}

static void test_edge_disc(void **state)
{
	struct pearl_measurement m;

	(void)state;
	measure_disc(&m, 30, 80, 80);
	assert_int_equal(m.pearl_count, 1);
	assert_int_equal(m.touches_edge, 1);
}

static void test_empty_frame(void **state)
{
	struct shape dust = { 100, 80, 2.5, 2.5, 0 };
	struct pearl_measurement m;
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &dust, grey); /* smaller than min_diameter_px */
	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 0);
	assert_double_equal(m.diameter_px, 0, 0);
}

static void test_saturated_disc(void **state)
{
	static const double white[3] = { 1, 1, 1 };
	struct shape s = { 100, 80, 40, 40, 0 };
	struct pearl_measurement m;
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, white);
	measure(&img, &m);
	image_free(&img);
	assert_double_equal(m.saturated_fraction, 1, 0.06);
	assert_double_equal(m.highlight_fraction, 1, 0.06);
}

/* Box blur of radius r, repeated: about a Gaussian of σ = sqrt(passes (2r+1)² − 1) / 12). */
static void blur(struct image *img, int r, int passes)
{
	size_t n = (size_t)img->width * img->height * img->channels;
	float *tmp = malloc(n * sizeof(float));

	assert_non_null(tmp);
	for (int k = 0; k < passes; k++) {
		for (int axis = 0; axis < 2; axis++) {
			memcpy(tmp, img->pixels, n * sizeof(float));
			for (int y = 0; y < img->height; y++) {
				for (int x = 0; x < img->width; x++) {
					for (int c = 0; c < img->channels; c++) {
						double sum = 0;

						for (int d = -r; d <= r; d++) {
							int xx = axis ? x : x + d;
							int yy = axis ? y + d : y;

							xx = xx < 0 ? 0 : xx >= img->width ? img->width - 1 : xx;
							yy = yy < 0 ? 0 : yy >= img->height ? img->height - 1 : yy;
							sum += tmp[((size_t)yy * img->width + xx) *
									   img->channels + c];
						}
						image_at(img, x, y)[c] = (float)(sum / (2 * r + 1));
					}
				}
			}
		}
	}
	free(tmp);
}

static void test_blurred_disc_less_sharp(void **state)
{
	struct shape s = { 100, 80, 40.3, 40.3, 0 };
	struct pearl_measurement sharp, soft;
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, grey);
	measure(&img, &sharp);
	blur(&img, 2, 3);
	measure(&img, &soft);
	image_free(&img);
	assert_true(soft.sharpness < 0.3 * sharp.sharpness);
	/* the soft mask integrates the blurred edge: the size holds */
	assert_double_equal(soft.diameter_px, 80.6, 0.3);
}

static void test_mean_lab(void **state)
{
	static const double rgb[3] = { 0.62, 0.55, 0.41 };
	struct shape s = { 100, 80, 40, 40, 0 };
	struct pearl_measurement m;
	double xyz[3], white[3], lab[3];
	struct image img;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, rgb);
	measure(&img, &m);
	image_free(&img);
	colour_srgb_linear_to_xyz(rgb, xyz);
	colour_d65_white_xyz(white);
	colour_xyz_to_lab(xyz, white, lab);
	for (int c = 0; c < 3; c++)
		assert_double_equal(m.mean_lab[c], lab[c], 0.05);
}

static void test_grey_frame(void **state)
{
	struct shape s = { 100.3, 80.6, 35.2, 35.2, 0 };
	struct pearl_measurement m;
	struct image img;

	(void)state;
	frame_init(&img, 1);
	draw(&img, &s, grey);
	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 1);
	assert_double_equal(m.diameter_px, 70.4, 0.2);
}

static void test_rendered_pearl(void **state)
{
	struct nacre n;
	struct nacre_table_spec spec;
	struct nacre_tables tables;
	struct render_scene sc;
	struct render_context *ctx;
	struct render_output out;
	struct pearl_measurement m;
	struct image img;

	(void)state;
	nacre_default(&n);
	n.periods = 20;
	nacre_table_spec_default(&spec);
	spec.angle_count = 16;
	spec.samples = 2;
	assert_int_equal(nacre_tables_build(&n, &spec, &tables), 0);

	render_scene_default(&sc);
	sc.pearl.tables = &tables;
	sc.camera.width = W;
	sc.camera.height = H;
	sc.camera.fill = 0.75; /* 120 px */
	sc.lights[0].el_deg = 0; /* a ring light on the camera axis */
	sc.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	for (int c = 0; c < 3; c++)
		sc.surroundings.top_rgb[c] = 0.5; /* a white dome, seen in the mirror */
	sc.pearl.position_mm[0] = 0.37;
	assert_int_equal(render_prepare(&sc, &ctx), 0);
	assert_int_equal(render_output_init(&out, &sc), 0);
	assert_int_equal(render_components(ctx, &out), 0);
	render_context_free(ctx);

	frame_init(&img, 3);
	for (int y = 0; y < H; y++) {
		for (int x = 0; x < W; x++) {
			const float *q = image_at(&out.composite, x, y);
			float *p = image_at(&img, x, y);

			for (int c = 0; c < 3; c++)
				p[c] = q[3] * q[c] + (1 - q[3]) * p[c];
		}
	}
	render_output_free(&out);
	nacre_tables_free(&tables);

	measure(&img, &m);
	image_free(&img);
	assert_int_equal(m.pearl_count, 1);
	assert_double_equal(m.diameter_px, 120, 0.5);
	assert_double_equal(m.centre_px[0], W / 2.0 + 0.37 * 120 / 8, 0.5);
	assert_double_equal(m.centre_px[1], H / 2.0, 0.5);
	assert_int_equal(m.shape, SHAPE_ROUND);
}

static void test_calibrate_scale(void **state)
{
	struct shape s = { 97.7, 82.4, 45.0, 45.0, 0 }; /* a 9 mm ball at 0.1 mm/px */
	struct vision_params p;
	struct pearl_measurement m;
	struct image img;
	double mm_per_px;

	(void)state;
	frame_init(&img, 3);
	draw(&img, &s, grey);
	vision_params_default(&p);
	assert_int_equal(vision_calibrate_scale(&img, 9.0, &p, &mm_per_px), 0);
	assert_double_equal(mm_per_px, 0.1, 0.0003);
	p.mm_per_px = mm_per_px;
	assert_int_equal(vision_measure(&img, &p, &m), 0);
	assert_double_equal(m.diameter_mm, 9.0, 1e-9);
	image_free(&img);
}

static void test_calibrate_needs_one_ball(void **state)
{
	struct vision_params p;
	struct image img;
	double mm_per_px = 1;

	(void)state;
	frame_init(&img, 3);
	vision_params_default(&p);
	assert_int_equal(vision_calibrate_scale(&img, 9.0, &p, &mm_per_px), -ENOENT);
	assert_double_equal(mm_per_px, 0, 0);
	assert_int_equal(vision_calibrate_scale(&img, -1, &p, &mm_per_px), -EINVAL);
	image_free(&img);
}

static double vignette(int x, int y)
{
	double dx = (x + 0.5 - W / 2.0) / (W / 2.0), dy = (y + 0.5 - H / 2.0) / (W / 2.0);

	return 1 - 0.35 * (dx * dx + dy * dy);
}

static void test_flat_field(void **state)
{
	struct image white, target, gain;
	double lo = 1e9, hi = 0;

	(void)state;
	frame_init(&white, 3);
	frame_init(&target, 3);
	for (int y = 0; y < H; y++)
		for (int x = 0; x < W; x++)
			for (int c = 0; c < 3; c++) {
				image_at(&white, x, y)[c] = (float)(0.8 * (1 - 0.1 * c) * vignette(x, y));
				image_at(&target, x, y)[c] = (float)(0.3 * vignette(x, y));
			}
	assert_int_equal(vision_flat_field(&white, &gain), 0);
	vision_apply_flat_field(&white, &gain);
	vision_apply_flat_field(&target, &gain);
	for (size_t i = 0; i < (size_t)W * H * 3; i += 3) {
		double v = target.pixels[i + 1];

		lo = fmin(lo, v);
		hi = fmax(hi, v);
		for (int c = 0; c < 3; c++)
			assert_double_equal(white.pixels[i + c] / white.pixels[c], 1, 0.01);
	}
	assert_true(hi / lo < 1.01);
	image_free(&white);
	image_free(&target);
	image_free(&gain);
}

static void test_bad_arguments(void **state)
{
	struct vision_params p;
	struct pearl_measurement m;
	struct image empty = { 0 }, img;

	(void)state;
	vision_params_default(&p);
	assert_int_equal(vision_measure(&empty, &p, &m), -EINVAL);
	frame_init(&img, 3);
	assert_int_equal(vision_measure(&img, NULL, &m), -EINVAL);
	p.mm_per_px = -1;
	assert_int_equal(vision_measure(&img, &p, &m), -EINVAL);
	image_free(&img);
}

/* ---- silhouettes: dark on a backlight ---------------------------------------------------- */

#define BACKLIGHT 0.7

static void frame_fill(struct image *img, int channels, double level)
{
	assert_int_equal(image_init(img, W, H, channels), 0);
	for (size_t i = 0; i < (size_t)W * H * channels; i++)
		img->pixels[i] = (float)level;
}

static void add_noise(struct image *img, double amplitude, unsigned seed)
{
	for (size_t i = 0; i < (size_t)img->width * img->height * img->channels; i++) {
		seed = seed * 1103515245u + 12345u;
		img->pixels[i] += (float)(amplitude * (((seed >> 8) & 0xffff) / 65535.0 - 0.5));
	}
}

static void silhouette_params(struct vision_params *p, double level)
{
	vision_params_default(p);
	p->polarity = VISION_DARK_ON_BRIGHT;
	p->background_level = level;
}

static void test_silhouette_disc(void **state)
{
	static const double black[3] = { 0.01, 0.01, 0.01 };
	static const double d[] = { 31.0, 60.4, 97.3 };
	struct vision_params p;
	struct pearl_measurement m, bright;
	struct image img;

	(void)state;
	for (size_t i = 0; i < sizeof(d) / sizeof(d[0]); i++) {
		struct shape s = { 101.37, 77.81, d[i] / 2, d[i] / 2, 0 };

		frame_fill(&img, 3, BACKLIGHT);
		draw(&img, &s, black);
		add_noise(&img, 0.02, 777 + (unsigned)i);
		/* a fixed level half-way, and Otsu's */
		for (int otsu = 0; otsu < 2; otsu++) {
			silhouette_params(&p, otsu ? 0 : BACKLIGHT / 2);
			assert_int_equal(vision_measure(&img, &p, &m), 0);
			assert_int_equal(m.pearl_count, 1);
			assert_int_equal(m.touches_edge, 0);
			assert_double_equal(m.diameter_px, d[i], 0.2);
			assert_double_equal(m.major_px, d[i], 0.3);
			assert_double_equal(m.centre_px[0], 101.37, 0.2);
			assert_double_equal(m.centre_px[1], 77.81, 0.2);
			assert_int_equal(m.shape, SHAPE_ROUND);
		}
		/* the same frame read bright on dark finds the background, not the pearl */
		vision_params_default(&p);
		p.background_level = BACKLIGHT / 2;
		assert_int_equal(vision_measure(&img, &p, &bright), 0);
		assert_true(bright.pearl_count != 1 || bright.touches_edge);
		image_free(&img);
	}
}

static void test_silhouette_ellipse_and_two(void **state)
{
	static const double dark[3] = { 0.05, 0.04, 0.03 };
	struct shape e = { 98.4, 81.3, 45.0, 32.0, 30 };
	struct shape s1 = { 50, 80, 30, 30, 0 }, s2 = { 150, 80, 25, 25, 0 };
	struct vision_params p;
	struct pearl_measurement m;
	struct image img;

	(void)state;
	silhouette_params(&p, BACKLIGHT / 2);
	frame_fill(&img, 3, BACKLIGHT);
	draw(&img, &e, dark);
	assert_int_equal(vision_measure(&img, &p, &m), 0);
	image_free(&img);
	assert_double_equal(m.major_px, 90.0, 0.3);
	assert_double_equal(m.minor_px, 64.0, 0.3);
	assert_double_equal(m.orientation_deg, 30, 0.5);

	frame_fill(&img, 1, BACKLIGHT);
	draw(&img, &s1, dark);
	draw(&img, &s2, dark);
	assert_int_equal(vision_measure(&img, &p, &m), 0);
	image_free(&img);
	assert_int_equal(m.pearl_count, 2);
	assert_double_equal(m.diameter_px, 60, 0.2);
}

/* The outline from the silhouette, the colour from the front-lit frame: a dark pearl whose
 * limb is as dark as the enclosure measures small in its own frame, whole in the pair. */
static void test_measure_pair(void **state)
{
	static const double black[3] = { 0.01, 0.01, 0.01 };
	static const double rgb[3] = { 0.12, 0.10, 0.11 };
	struct shape s = { 97.6, 83.2, 42.1, 42.1, 0 };
	struct shape inner = { 97.6, 83.2, 38.5, 38.5, 0 }, spot = { 90, 75, 4, 4, 0 };
	struct vision_params p, front;
	struct pearl_measurement m, alone;
	struct image sil, lit, grey_lit, small;
	double xyz[3], white[3], lab[3], limb[3];

	(void)state;
	frame_fill(&sil, 3, BACKLIGHT);
	draw(&sil, &s, black);
	add_noise(&sil, 0.01, 4242);
	/* the lit view: the body colour, a limb fading into the dark ground, a highlight */
	frame_init(&lit, 3);
	for (int c = 0; c < 3; c++)
		limb[c] = BG + 0.1 * (rgb[c] - BG);
	draw(&lit, &s, limb);
	draw(&lit, &inner, rgb);
	draw(&lit, &spot, (const double[3]){ 1, 1, 1 });

	silhouette_params(&p, BACKLIGHT / 2);
	assert_int_equal(vision_measure_pair(&sil, &lit, &p, &m), 0);
	assert_int_equal(m.pearl_count, 1);
	assert_double_equal(m.diameter_px, 84.2, 0.2);
	assert_double_equal(m.centre_px[0], 97.6, 0.2);
	/* the interior (4 px inside the outline: within the body disc) of the lit frame: the body
	 * colour and the spot's share of it, nothing of the black silhouette */
	{
		double a_in = M_PI * (42.1 - 4) * (42.1 - 4), a_spot = M_PI * 16, mix[3];

		for (int c = 0; c < 3; c++)
			mix[c] = (rgb[c] * (a_in - a_spot) + a_spot) / a_in;
		colour_srgb_linear_to_xyz(mix, xyz);
		colour_d65_white_xyz(white);
		colour_xyz_to_lab(xyz, white, lab);
		for (int c = 0; c < 3; c++)
			assert_double_equal(m.mean_lab[c], lab[c], 0.6);
	}
	/* the spot's share of the whole pearl */
	assert_double_equal(m.highlight_fraction, 16.0 / (42.1 * 42.1), 0.004);
	assert_true(m.sharpness > 0);

	/* the lit frame alone, bright on dark, reads the dark pearl small */
	vision_params_default(&front);
	front.background_level = 0.05;
	assert_int_equal(vision_measure(&lit, &front, &alone), 0);
	assert_true(alone.diameter_px < 84.2 - 5);

	/* a grey colour frame is fine; another size or a bad polarity is not */
	frame_init(&grey_lit, 1);
	draw(&grey_lit, &s, grey);
	assert_int_equal(vision_measure_pair(&sil, &grey_lit, &p, &m), 0);
	assert_double_equal(m.diameter_px, 84.2, 0.2);
	assert_int_equal(image_init(&small, W / 2, H, 3), 0);
	memset(small.pixels, 0, sizeof(float) * (size_t)(W / 2) * H * 3);
	assert_int_equal(vision_measure_pair(&sil, &small, &p, &m), -EINVAL);
	p.polarity = (enum vision_polarity)7;
	assert_int_equal(vision_measure_pair(&sil, &lit, &p, &m), -EINVAL);
	image_free(&sil);
	image_free(&lit);
	image_free(&grey_lit);
	image_free(&small);
}

static void test_calibrate_scale_silhouette(void **state)
{
	static const double black[3] = { 0.0, 0.0, 0.0 };
	struct shape s = { 97.7, 82.4, 45.0, 45.0, 0 }; /* a 9 mm ball at 0.1 mm/px */
	struct vision_params p;
	struct image img;
	double mm_per_px;

	(void)state;
	frame_fill(&img, 3, BACKLIGHT);
	draw(&img, &s, black);
	silhouette_params(&p, BACKLIGHT / 2);
	assert_int_equal(vision_calibrate_scale(&img, 9.0, &p, &mm_per_px), 0);
	assert_double_equal(mm_per_px, 0.1, 0.0003);
	/* a backlit empty seat holds no ball */
	image_free(&img);
	frame_fill(&img, 3, BACKLIGHT);
	assert_int_equal(vision_calibrate_scale(&img, 9.0, &p, &mm_per_px), -ENOENT);
	image_free(&img);
}

static void test_shape_classes(void **state)
{
	(void)state;
	assert_int_equal(vision_shape_classify(0.995, 0.002, 0.01, 0), SHAPE_ROUND);
	assert_int_equal(vision_shape_classify(0.96, 0.002, 0.01, 0), SHAPE_NEAR_ROUND);
	assert_int_equal(vision_shape_classify(0.80, 0.002, 0.01, 0), SHAPE_OVAL);
	assert_int_equal(vision_shape_classify(0.80, 0.008, 0.03, 5), SHAPE_DROP);
	assert_int_equal(vision_shape_classify(0.72, 0.015, 0.034, 178), SHAPE_DROP);
	assert_int_equal(vision_shape_classify(0.96, 0.014, 0.023, 10), SHAPE_SEMI_BAROQUE);
	assert_int_equal(vision_shape_classify(0.70, 0.008, 0.03, 90), SHAPE_BUTTON);
	assert_int_equal(vision_shape_classify(0.97, 0.02, 0.05, 0), SHAPE_SEMI_BAROQUE);
	assert_int_equal(vision_shape_classify(0.90, 0.05, 0.05, 0), SHAPE_BAROQUE);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_disc_diameter),
		cmocka_unit_test(test_disc_centre),
		cmocka_unit_test(test_disc_round),
		cmocka_unit_test(test_disc_noise),
		cmocka_unit_test(test_ellipse),
		cmocka_unit_test(test_two_discs),
		cmocka_unit_test(test_edge_disc),
		cmocka_unit_test(test_empty_frame),
		cmocka_unit_test(test_saturated_disc),
		cmocka_unit_test(test_blurred_disc_less_sharp),
		cmocka_unit_test(test_mean_lab),
		cmocka_unit_test(test_grey_frame),
		cmocka_unit_test(test_rendered_pearl),
		cmocka_unit_test(test_calibrate_scale),
		cmocka_unit_test(test_calibrate_needs_one_ball),
		cmocka_unit_test(test_flat_field),
		cmocka_unit_test(test_bad_arguments),
		cmocka_unit_test(test_silhouette_disc),
		cmocka_unit_test(test_silhouette_ellipse_and_two),
		cmocka_unit_test(test_measure_pair),
		cmocka_unit_test(test_calibrate_scale_silhouette),
		cmocka_unit_test(test_shape_classes),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
