/* The simulated feeder: hands out synthetic pearls drawn from the world's population, seats
 * each in front of the camera and records its truth; eject() records the bin. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "backends.h"
#include "render_controls.h"
#include "rng.h"
#include "sim_world.h"

struct body_family {
	const char *name;
	double weight;       /* share of the population */
	double rgb[3];       /* linear albedo */
	double interference; /* pigment dims the luminous body (see docs/model.md, presets) */
};

/* Albedos after the presets of core/pearl_preset.c and the trade's colour names. */
static const struct body_family families[SIM_BODY_FAMILY_COUNT] = {
	[SIM_BODY_WHITE] = { "white", 0.35, { 0.90, 0.89, 0.87 }, 1.0 },
	[SIM_BODY_CREAM] = { "cream", 0.25, { 0.90, 0.85, 0.72 }, 1.0 },
	[SIM_BODY_ROSE] = { "rose", 0.15, { 0.90, 0.85, 0.84 }, 1.0 },
	[SIM_BODY_GOLDEN] = { "golden", 0.15, { 0.85, 0.60, 0.25 }, 0.35 },
	[SIM_BODY_DARK] = { "dark", 0.10, { 0.10, 0.10, 0.11 }, 0.08 },
};

const char *sim_body_family_name(enum sim_body_family f)
{
	return (unsigned)f < SIM_BODY_FAMILY_COUNT ? families[f].name : "unknown";
}

static double uniform_in(struct rng *r, double lo, double hi)
{
	return lo + (hi - lo) * rng_uniform(r);
}

/* Every draw happens, in this order, whatever the outcome, so adding a branch does not shift
 * the later parameters of other pearls. */
void sim_population_draw(const struct sim_population *p, uint64_t seed, uint64_t index,
			 struct sim_pearl_truth *t)
{
	struct render_scene scene;
	struct render_controls controls;
	struct render_pearl *pearl;
	struct rng r;
	double u_shape, u_kind, u_ratio, u_taper, u_sign, u_family, axis[3], angle, jr, jphi;
	double steps, tint[3], u_relief;
	uint64_t tex_seed, relief_seed;
	int k, f;

	rng_stream(&r, seed, index);
	memset(t, 0, sizeof(*t));
	t->id = index + 1;
	t->index = index;
	t->seed = seed;
	t->bin = -1;

	render_scene_default(&scene);
	pearl = &scene.pearl;
	pearl->diameter_mm = uniform_in(&r, p->diameter_mm_min, p->diameter_mm_max);

	u_shape = rng_uniform(&r);
	u_kind = rng_uniform(&r);
	u_ratio = rng_uniform(&r);
	u_taper = rng_uniform(&r);
	u_sign = rng_uniform(&r);
	u_relief = rng_uniform(&r);
	relief_seed = rng_next(&r);
	if (u_shape < p->off_round_fraction) {
		switch ((int)(u_kind * 4) & 3) {
		case 0:
			pearl->shape = RENDER_SHAPE_OVAL;
			pearl->axis_ratio = 1.1 + 0.25 * u_ratio;
			break;
		case 1:
			pearl->shape = RENDER_SHAPE_BUTTON;
			pearl->axis_ratio = 0.65 + 0.25 * u_ratio;
			break;
		case 2:
			pearl->shape = RENDER_SHAPE_DROP;
			pearl->axis_ratio = 1.05 + 0.25 * u_ratio;
			pearl->taper = (u_sign < 0.5 ? -1 : 1) * (0.1 + 0.2 * u_taper);
			break;
		default:
			pearl->shape = RENDER_SHAPE_BAROQUE;
			pearl->relief_amplitude = 0.06 + 0.14 * u_relief;
			pearl->relief_seed = relief_seed;
			break;
		}
	}

	/* a random turn: axis uniform on the sphere, angle uniform */
	{
		double z = uniform_in(&r, -1, 1), phi = uniform_in(&r, 0, 2 * M_PI);
		double s = sqrt(1 - z * z);

		axis[0] = s * cos(phi);
		axis[1] = s * sin(phi);
		axis[2] = z;
		angle = uniform_in(&r, 0, 360);
		render_rotation_axis_angle(axis, angle, pearl->orientation);
	}

	u_family = rng_uniform(&r);
	for (f = 0; f < SIM_BODY_FAMILY_COUNT - 1; f++) {
		if (u_family < families[f].weight)
			break;
		u_family -= families[f].weight;
	}
	t->family = (enum sim_body_family)f;
	for (int c = 0; c < 3; c++)
		tint[c] = uniform_in(&r, -0.02, 0.02);
	for (int c = 0; c < 3; c++) {
		double v = families[f].rgb[c] + tint[c];

		pearl->body_rgb[c] = v < 0 ? 0 : v > 1 ? 1 : v;
	}

	nacre_default(&t->nacre);
	t->nacre.periods = p->nacre_periods ? p->nacre_periods : SIM_NACRE_PERIODS;
	steps = p->aragonite_nm_step > 0 ?
			floor((p->aragonite_nm_max - p->aragonite_nm_min) / p->aragonite_nm_step +
			      1e-9) :
			0;
	k = (int)(rng_uniform(&r) * (steps + 1));
	if (k > steps)
		k = (int)steps;
	t->nacre.aragonite_nm = p->aragonite_nm_min + k * p->aragonite_nm_step;

	controls.luster = rng_uniform(&r);
	controls.depth = rng_uniform(&r);
	controls.grain = rng_uniform(&r);
	t->luster = controls.luster;
	t->depth = controls.depth;
	t->grain = controls.grain;
	render_controls_apply(&controls, &scene);
	pearl->interference_strength *= families[f].interference;

	pearl->blemish_density_per_mm2 = uniform_in(&r, 0, p->blemish_density_max_per_mm2);
	tex_seed = rng_next(&r);
	pearl->seed = tex_seed;

	jr = p->position_jitter_mm * sqrt(rng_uniform(&r));
	jphi = uniform_in(&r, 0, 2 * M_PI);
	pearl->position_mm[0] = jr * cos(jphi);
	pearl->position_mm[1] = jr * sin(jphi);
	pearl->position_mm[2] = 0;

	pearl->tables = NULL;
	t->pearl = *pearl;
}

void sim_pearl_scene(const struct sim_pearl_truth *t, struct render_scene *scene)
{
	struct render_controls controls = { .depth = t->depth, .luster = t->luster,
					    .grain = t->grain };

	render_scene_default(scene);
	render_controls_apply(&controls, scene);
	scene->pearl = t->pearl;
	scene->pearl.tables = NULL;
}

/* ---- the feeder ops ---------------------------------------------------------------------- */

struct feeder_sim {
	struct sim_world *world;
	uint64_t seed;
	uint64_t count;
	uint64_t next_index;
};

static int feeder_sim_open(struct feeder *f, const struct feeder_config *cfg,
			   struct sim_world *world)
{
	const struct sim_population *pop;
	struct feeder_sim *s;

	if (!world) {
		snprintf(f->error, sizeof(f->error), "sim feeder: no sim world");
		return -EINVAL;
	}
	if (cfg->bin_count < 0 || cfg->bin_count > HAL_MAX_BINS || cfg->population < 0) {
		snprintf(f->error, sizeof(f->error),
			 "sim feeder: bin_count must be 0..%d and population >= 0", HAL_MAX_BINS);
		return -EINVAL;
	}
	s = calloc(1, sizeof(*s));
	if (!s) {
		snprintf(f->error, sizeof(f->error), "sim feeder: out of memory");
		return -ENOMEM;
	}
	pop = sim_world_population(world);
	s->world = world;
	s->seed = cfg->seed ? cfg->seed : pop->seed;
	s->count = (uint64_t)(cfg->population > 0 ? cfg->population : pop->count);
	f->priv = s;
	f->bin_count = cfg->bin_count;
	return 0;
}

static int feeder_sim_next(struct feeder *f, uint64_t *pearl_id, int timeout_ms)
{
	struct feeder_sim *s = f->priv;
	struct sim_pearl_truth t;
	int ret;

	(void)timeout_ms; /* a pearl is always ready until the population runs out */
	if (!s)
		return -EBADF;
	if (s->next_index >= s->count) {
		snprintf(f->error, sizeof(f->error), "sim feeder: all %llu pearls handed out",
			 (unsigned long long)s->count);
		return -ENODATA;
	}
	sim_population_draw(sim_world_population(s->world), s->seed, s->next_index, &t);
	ret = sim_world_place(s->world, &t, f->error, sizeof(f->error));
	if (ret)
		return ret;
	s->next_index++;
	*pearl_id = t.id;
	return 0;
}

static int feeder_sim_eject(struct feeder *f, int bin)
{
	struct feeder_sim *s = f->priv;
	int bins = f->bin_count > 0 ? f->bin_count : HAL_MAX_BINS;

	if (!s)
		return -EBADF;
	if (bin < 0 || bin >= bins) {
		snprintf(f->error, sizeof(f->error), "sim feeder: bin %d not in 0..%d", bin,
			 bins - 1);
		return -EINVAL;
	}
	if (sim_world_eject(s->world, bin, NULL)) {
		snprintf(f->error, sizeof(f->error), "sim feeder: no pearl in place to eject");
		return -ENOENT;
	}
	return 0;
}

static void feeder_sim_close(struct feeder *f)
{
	free(f->priv);
	f->priv = NULL;
}

const struct feeder_ops feeder_sim_ops = {
	.name = "sim",
	.open = feeder_sim_open,
	.next = feeder_sim_next,
	.eject = feeder_sim_eject,
	.close = feeder_sim_close,
};
