/* The fit's model frame for a given pearl (pearl_fit_render_frame) and the blemish truth the
 * sim knows, counted as the fit counts it (pearl_fit_visible_blemish_density*). */
#include "pearl_fit.h"
#include "pearl_fit_private.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "render_geometry.h"

int pearl_fit_render_frame(const struct pearl_fit_rig *rig, const struct render_pearl *pearl,
			   const struct render_blur *blur, int pattern,
			   const double background_rgb[3], struct image *frame)
{
	struct render_scene s;
	struct render_context *ctx;
	struct render_output out;
	double F, bg[3];
	int w, h, err;

	if (!rig || !pearl || !blur || !background_rgb || !frame || !fit_rig_ok(rig) ||
	    pattern < 0 || pattern >= rig->pattern_count || !pearl->tables)
		return -EINVAL;
	w = rig->camera.width;
	h = rig->camera.height;
	F = rig->frame_per_radiance[pattern];
	for (int c = 0; c < 3; c++) {
		if (!(background_rgb[c] >= 0) || !isfinite(background_rgb[c]))
			return -EINVAL;
		bg[c] = background_rgb[c] / F; /* the enclosure's radiance, which the pearl mirrors */
	}
	if (!frame->pixels || frame->width != w || frame->height != h || frame->channels != 3) {
		image_free(frame);
		err = image_init(frame, w, h, 3);
		if (err)
			return err;
	}
	render_scene_default(&s);
	s.pearl = *pearl;
	s.camera = rig->camera;
	s.blur = *blur;
	s.light_count = 0;
	for (int k = 0; k < rig->led_count; k++)
		if (rig->drive[pattern][k] > 0 && rig->leds[k].power > 0) {
			s.lights[s.light_count] = rig->leds[k];
			s.lights[s.light_count].power *= rig->drive[pattern][k];
			s.light_count++;
		}
	s.surroundings.kind = RENDER_SURROUNDINGS_UNIFORM;
	memcpy(s.surroundings.top_rgb, bg, sizeof(bg));
	memcpy(s.surroundings.bottom_rgb, bg, sizeof(bg));
	s.mask = RENDER_MASK_ALL;
	err = render_prepare(&s, &ctx);
	if (err)
		return err;
	err = render_output_init_composite(&out, &s);
	if (!err) {
		err = render_components(ctx, &out);
		if (!err)
			for (size_t i = 0; i < (size_t)w * h; i++) {
				const float *in = out.composite.pixels + 4 * i;

				/* the pearl over the enclosure, in frame units */
				for (int c = 0; c < 3; c++)
					frame->pixels[3 * i + c] =
						(float)(F * (in[c] * in[3] + bg[c] * (1 - in[3])));
			}
		render_output_free(&out);
	}
	render_context_free(ctx);
	return err;
}

/* The outward unit normal (world) of the pearl's surface in its own direction u, from the
 * radial function: the surface is x = r(u) u, F(x) = |x| − r(x/|x|), ∇F = u − (∇r)_t / r
 * with (∇r)_t the part of ∂r/∂u across u. Also the point (world, from the centre) and the
 * area element dA / dΩ = r² / (n·u). */
static double surface_at(const struct render_geometry *g, const double rot[3][3],
			 const double u[3], double p[3], double n[3])
{
	float uf[3] = { (float)u[0], (float)u[1], (float)u[2] }, gr[3];
	double r = render_geometry_radius(g, uf, gr), gu = 0, nl[3], nu;

	for (int k = 0; k < 3; k++)
		gu += gr[k] * u[k];
	for (int k = 0; k < 3; k++)
		nl[k] = u[k] - (gr[k] - gu * u[k]) / r;
	normalize3(nl);
	nu = dot3(nl, u);
	for (int k = 0; k < 3; k++) {
		p[k] = 0;
		n[k] = 0;
		for (int j = 0; j < 3; j++) {
			p[k] += rot[k][j] * r * u[j];
			n[k] += rot[k][j] * nl[j];
		}
	}
	return r * r / nu;
}

static int in_zone(const struct pearl_fit_rig *rig, const struct render_pearl *pearl,
		   const double p[3], const double n[3], double zone_cos)
{
	double v[3];

	for (int k = 0; k < 3; k++)
		v[k] = rig->camera.position_mm[k] - (pearl->position_mm[k] + p[k]);
	return normalize3(v) == 0 && dot3(n, v) >= zone_cos;
}

int pearl_fit_visible_blemish_density_zone(const struct pearl_fit_rig *rig,
					   const struct render_pearl *pearl, double zone_deg,
					   double *density_per_mm2)
{
	struct render_geometry g;
	double zc = cos(zone_deg * M_PI / 180), area = 0, (*c)[3];
	int n, seen = 0, nq = 16384;

	if (!rig || !pearl || !density_per_mm2 || !(zone_deg > 0 && zone_deg <= 90) ||
	    render_geometry_check(pearl) || !(pearl->diameter_mm > 0) ||
	    !(pearl->blemish_radius_mm > 0))
		return -EINVAL;
	n = render_blemish_count(pearl);
	if (n < 0)
		return n;
	c = malloc(sizeof(*c) * (size_t)(n ? n : 1));
	if (!c)
		return -ENOMEM;
	render_blemish_centres(pearl, n, c);
	render_geometry_init(&g, pearl);
	/* the zone's area: Fibonacci directions over the pearl's own sphere (Swinbank & Purser
	 * 2006), dA = r² / (n·u) dΩ */
	for (int i = 0; i < nq; i++) {
		double z = 1 - (2.0 * i + 1) / nq, rho = sqrt(1 - z * z), phi = i * M_PI * (3 - sqrt(5.0));
		double u[3] = { rho * cos(phi), rho * sin(phi), z }, p[3], nn[3];
		double da = surface_at(&g, pearl->orientation, u, p, nn);

		if (in_zone(rig, pearl, p, nn, zc))
			area += da * 4 * M_PI / nq;
	}
	/* the spots with centres in the zone: the renderer draws every one whole, the patch of
	 * the surface about its centre's direction u, centred at r(u) u (render.c
	 * blemish_coverage) */
	for (int i = 0; i < n; i++) {
		double p[3], nn[3];

		surface_at(&g, pearl->orientation, c[i], p, nn);
		seen += in_zone(rig, pearl, p, nn, zc);
	}
	free(c);
	*density_per_mm2 = area > 0 ? seen / area : 0;
	return 0;
}

int pearl_fit_visible_blemish_density(const struct pearl_fit_rig *rig,
				      const struct render_pearl *pearl, double *density_per_mm2)
{
	struct pearl_fit_options o;

	pearl_fit_options_default(&o);
	return pearl_fit_visible_blemish_density_zone(rig, pearl, o.zone_deg, density_per_mm2);
}
