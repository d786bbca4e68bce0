/* The simulated rig's shared state (sim_world.h). One mutex guards the lights, the seated
 * pearl and the truths; a second one guards the table cache, held while a table is built so
 * two threads never build the same one, and never together with the first. */
#include "sim_world.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "sensor_model.h"

#define SIM_MAX_TABLES 1024 /* distinct nacres the grid may give */

struct table_entry {
	struct nacre nacre;
	struct nacre_tables tables;
};

struct truth_slot {
	bool valid;
	struct sim_pearl_truth truth;
	const struct nacre_tables *tables;
};

struct sim_world {
	struct sim_geometry geometry;
	struct sim_population population;
	char *cache_dir;

	pthread_mutex_t lock; /* everything below up to tables_lock */
	double power[HAL_MAX_CHANNELS];
	struct truth_slot *slots; /* by index */
	size_t slot_cap;
	int pearl_count;
	bool seated;
	uint64_t seated_index;

	pthread_mutex_t tables_lock;
	struct table_entry **entries;
	int entry_count, entry_cap;
};

void sim_table_spec(struct nacre_table_spec *spec)
{
	nacre_table_spec_default(spec);
	spec->angle_count = SIM_TABLE_ANGLE_COUNT;
	spec->samples = SIM_TABLE_SAMPLES;
}

void sim_geometry_default(struct sim_geometry *g)
{
	static const double dirs[4][2] = { { 1, 0 }, { 0, 1 }, { -1, 0 }, { 0, -1 } };

	memset(g, 0, sizeof(*g));
	g->camera_position_mm[2] = 100.0;
	g->camera_up[1] = 1.0;
	g->focal_length_mm = 25.0;
	g->sensor_width_mm = 6.4;
	g->led_count = 4;
	for (int i = 0; i < 4; i++) {
		struct sim_led *led = &g->leds[i];

		led->position_mm[0] = 40.0 * dirs[i][0];
		led->position_mm[1] = 40.0 * dirs[i][1];
		led->position_mm[2] = 40.0;
		led->radius_mm = 2.5;
		led->power = 40.0 * 40.0 * 2; /* d² = 3200 mm²: irradiance 1 at the seat */
		led->spectrum.kind = ILLUMINANT_D65;
	}
	for (int c = 0; c < 3; c++) {
		g->enclosure_rgb[c] = 0.02;
		g->backlight_rgb[c] = 1.0;
	}
}

void sim_population_default(struct sim_population *p)
{
	memset(p, 0, sizeof(*p));
	p->seed = 1;
	p->count = 100;
	p->diameter_mm_min = 6.0;
	p->diameter_mm_max = 10.0;
	p->aragonite_nm_min = 300.0;
	p->aragonite_nm_max = 420.0;
	p->aragonite_nm_step = 10.0;
	p->off_round_fraction = 0.2;
	p->blemish_density_max_per_mm2 = 0.05;
	p->position_jitter_mm = 0.5;
	p->nacre_periods = SIM_NACRE_PERIODS;
}

void sim_camera_config_default(struct camera_config *cfg)
{
	struct sensor_model m;

	sensor_model_default(&m);
	memset(cfg, 0, sizeof(*cfg));
	snprintf(cfg->driver, sizeof(cfg->driver), "sim");
	cfg->format = CAMERA_FORMAT_RGB24;
	cfg->width = 640;
	cfg->height = 480;
	cfg->buffer_count = 4;
	cfg->bit_depth = m.bit_depth;
	cfg->read_noise_e = m.read_noise_e;
	cfg->full_well_e = m.full_well_e;
	cfg->dark_current_e_per_s = m.dark_current_e_per_s;
	cfg->black_level_dn = m.black_level_dn;
	cfg->vignetting = m.vignetting;
	cfg->bayer = m.bayer;
	cfg->seed = 1;
}

static int finite3(const double v[3])
{
	return isfinite(v[0]) && isfinite(v[1]) && isfinite(v[2]);
}

static int geometry_check(const struct sim_geometry *g, char *err, size_t len)
{
	double d[3], dd = 0;

	if (!finite3(g->camera_position_mm) || !finite3(g->camera_target_mm) ||
	    !finite3(g->camera_up)) {
		snprintf(err, len, "camera position, target and up must be finite");
		return -EINVAL;
	}
	for (int k = 0; k < 3; k++) {
		d[k] = g->camera_target_mm[k] - g->camera_position_mm[k];
		dd += d[k] * d[k];
	}
	if (!(dd > 0)) {
		snprintf(err, len, "camera target must differ from its position");
		return -EINVAL;
	}
	if (!(g->focal_length_mm > 0) || !(g->sensor_width_mm > 0)) {
		snprintf(err, len, "camera focal length and sensor width must be > 0");
		return -EINVAL;
	}
	if (g->led_count < 0 || g->led_count > RENDER_MAX_LIGHTS) {
		snprintf(err, len, "led_count %d: the sim renders 0..%d LEDs", g->led_count,
			 RENDER_MAX_LIGHTS);
		return -EINVAL;
	}
	for (int i = 0; i < g->led_count; i++) {
		const struct sim_led *l = &g->leds[i];

		if (!finite3(l->position_mm) || !(l->radius_mm >= 0) || !(l->power >= 0) ||
		    !isfinite(l->power) || !isfinite(l->radius_mm)) {
			snprintf(err, len, "LED %d: position finite, radius and power >= 0", i);
			return -EINVAL;
		}
	}
	for (int c = 0; c < 3; c++)
		if (!(g->enclosure_rgb[c] >= 0) || !isfinite(g->enclosure_rgb[c])) {
			snprintf(err, len, "enclosure_rgb must be >= 0");
			return -EINVAL;
		}
	if (!g->backlight)
		return 0;
	if (g->backlight_channel < 0 || g->backlight_channel >= g->led_count) {
		snprintf(err, len, "backlight channel %d is not a light channel (0..%d)",
			 g->backlight_channel, g->led_count - 1);
		return -EINVAL;
	}
	for (int c = 0; c < 3; c++)
		if (!(g->backlight_rgb[c] >= 0) || !isfinite(g->backlight_rgb[c])) {
			snprintf(err, len, "backlight_rgb must be finite and >= 0");
			return -EINVAL;
		}
	return 0;
}

double sim_geometry_backlight_drive(const struct sim_geometry *g, const double *power)
{
	if (!g->backlight || g->backlight_channel < 0 || g->backlight_channel >= g->led_count)
		return 0;
	return power[g->backlight_channel];
}

bool sim_geometry_is_led(const struct sim_geometry *g, int c)
{
	return c >= 0 && c < g->led_count && !(g->backlight && c == g->backlight_channel);
}

static int population_check(const struct sim_population *p, char *err, size_t len)
{
	double steps;

	if (p->count < 0) {
		snprintf(err, len, "population count must be >= 0");
		return -EINVAL;
	}
	if (!(p->diameter_mm_min > 0) || !(p->diameter_mm_max >= p->diameter_mm_min) ||
	    !isfinite(p->diameter_mm_max)) {
		snprintf(err, len, "diameters: need 0 < min <= max");
		return -EINVAL;
	}
	if (!(p->aragonite_nm_min > 0) || !(p->aragonite_nm_max >= p->aragonite_nm_min) ||
	    !isfinite(p->aragonite_nm_max) || !(p->aragonite_nm_step >= 0)) {
		snprintf(err, len, "aragonite: need 0 < min <= max and step >= 0");
		return -EINVAL;
	}
	steps = p->aragonite_nm_step > 0 ?
			(p->aragonite_nm_max - p->aragonite_nm_min) / p->aragonite_nm_step : 0;
	if (!(steps < SIM_MAX_TABLES)) {
		snprintf(err, len, "aragonite grid has more than %d steps: make the step larger",
			 SIM_MAX_TABLES);
		return -EINVAL;
	}
	if (!(p->off_round_fraction >= 0 && p->off_round_fraction <= 1) ||
	    !(p->blemish_density_max_per_mm2 >= 0) || !isfinite(p->blemish_density_max_per_mm2) ||
	    !(p->position_jitter_mm >= 0) || !isfinite(p->position_jitter_mm)) {
		snprintf(err, len, "off_round_fraction in [0, 1], blemish density and jitter >= 0");
		return -EINVAL;
	}
	if (p->nacre_periods < 0 || p->nacre_periods > 100000) {
		snprintf(err, len, "nacre_periods must be 0..100000");
		return -EINVAL;
	}
	return 0;
}

int sim_world_check(const struct sim_geometry *geometry, const struct sim_population *population,
		    char *err, size_t err_len)
{
	char buf[HAL_ERROR_LEN];
	int ret;

	if (!geometry || !population) {
		snprintf(err, err_len, "sim world: no geometry or population");
		return -EINVAL;
	}
	ret = geometry_check(geometry, buf, sizeof(buf));
	if (!ret)
		ret = population_check(population, buf, sizeof(buf));
	if (ret)
		snprintf(err, err_len, "sim world: %s", buf);
	return ret;
}

int sim_world_create(struct sim_world **world, const struct sim_geometry *geometry,
		     const struct sim_population *population, const char *cache_dir)
{
	struct sim_world *w;
	char err[HAL_ERROR_LEN];

	*world = NULL;
	if (sim_world_check(geometry, population, err, sizeof(err)))
		return -EINVAL;
	w = calloc(1, sizeof(*w));
	if (!w)
		return -ENOMEM;
	w->geometry = *geometry;
	w->population = *population;
	if (!w->population.nacre_periods)
		w->population.nacre_periods = SIM_NACRE_PERIODS;
	if (cache_dir && cache_dir[0]) {
		w->cache_dir = strdup(cache_dir);
		if (!w->cache_dir)
			goto out_free;
	}
	if (pthread_mutex_init(&w->lock, NULL))
		goto out_free_dir;
	if (pthread_mutex_init(&w->tables_lock, NULL))
		goto out_destroy_lock;
	*world = w;
	return 0;

out_destroy_lock:
	pthread_mutex_destroy(&w->lock);
out_free_dir:
	free(w->cache_dir);
out_free:
	free(w);
	return -ENOMEM;
}

void sim_world_destroy(struct sim_world *w)
{
	if (!w)
		return;
	for (int i = 0; i < w->entry_count; i++) {
		nacre_tables_free(&w->entries[i]->tables);
		free(w->entries[i]);
	}
	free(w->entries);
	free(w->slots);
	pthread_mutex_destroy(&w->tables_lock);
	pthread_mutex_destroy(&w->lock);
	free(w->cache_dir);
	free(w);
}

const struct sim_geometry *sim_world_geometry(const struct sim_world *w)
{
	return &w->geometry;
}

const struct sim_population *sim_world_population(const struct sim_world *w)
{
	return &w->population;
}

int sim_world_set_lights(struct sim_world *w, int count, const double *power)
{
	if (count < 0 || count > w->geometry.led_count || (count && !power))
		return -EINVAL;
	for (int c = 0; c < count; c++)
		if (!(power[c] >= 0 && power[c] <= 1))
			return -EINVAL;
	pthread_mutex_lock(&w->lock);
	for (int c = 0; c < HAL_MAX_CHANNELS; c++)
		w->power[c] = c < count ? power[c] : 0;
	pthread_mutex_unlock(&w->lock);
	return 0;
}

void sim_world_get_lights(struct sim_world *w, double *power)
{
	pthread_mutex_lock(&w->lock);
	memcpy(power, w->power, sizeof(w->power));
	pthread_mutex_unlock(&w->lock);
}

static int nacre_same(const struct nacre *a, const struct nacre *b)
{
	return a->aragonite_index == b->aragonite_index && a->aragonite_nm == b->aragonite_nm &&
	       a->aragonite_jitter_nm == b->aragonite_jitter_nm &&
	       a->organic_index == b->organic_index && a->organic_nm == b->organic_nm &&
	       a->organic_jitter_nm == b->organic_jitter_nm && a->periods == b->periods &&
	       a->nucleus_index == b->nucleus_index;
}

int sim_world_tables(struct sim_world *w, const struct nacre *nacre,
		     const struct nacre_tables **tables, char *err, size_t err_len)
{
	struct nacre_table_spec spec;
	struct table_entry *e;
	enum nacre_tables_source source;
	int store_error = 0, ret;

	*tables = NULL;
	ret = nacre_validate(nacre, err, err_len);
	if (ret)
		return ret;
	pthread_mutex_lock(&w->tables_lock);
	for (int i = 0; i < w->entry_count; i++)
		if (nacre_same(&w->entries[i]->nacre, nacre)) {
			*tables = &w->entries[i]->tables;
			pthread_mutex_unlock(&w->tables_lock);
			return 0;
		}
	ret = -ENOMEM;
	if (w->entry_count == w->entry_cap) {
		int cap = w->entry_cap ? 2 * w->entry_cap : 16;
		struct table_entry **n = realloc(w->entries, (size_t)cap * sizeof(*n));

		if (!n)
			goto out_unlock;
		w->entries = n;
		w->entry_cap = cap;
	}
	e = calloc(1, sizeof(*e));
	if (!e)
		goto out_unlock;
	e->nacre = *nacre;
	sim_table_spec(&spec);
	ret = nacre_tables_get(nacre, &spec, w->cache_dir, &e->tables, &source, &store_error);
	if (ret) {
		free(e);
		goto out_unlock;
	}
	/* a store failure only costs a rebuild next run: not an error */
	w->entries[w->entry_count++] = e;
	*tables = &e->tables;
out_unlock:
	pthread_mutex_unlock(&w->tables_lock);
	if (ret)
		snprintf(err, err_len, "sim: cannot build nacre tables: %s", strerror(-ret));
	return ret;
}

int sim_world_table_count(struct sim_world *w)
{
	int n;

	pthread_mutex_lock(&w->tables_lock);
	n = w->entry_count;
	pthread_mutex_unlock(&w->tables_lock);
	return n;
}

int sim_world_place(struct sim_world *w, const struct sim_pearl_truth *truth, char *err,
		    size_t err_len)
{
	const struct nacre_tables *tables;
	struct truth_slot *s;
	uint64_t index = truth->index;
	int ret;

	if (truth->id != index + 1 || index >= (uint64_t)INT32_MAX) {
		snprintf(err, err_len, "sim: pearl id %llu does not match its index",
			 (unsigned long long)truth->id);
		return -EINVAL;
	}
	ret = sim_world_tables(w, &truth->nacre, &tables, err, err_len);
	if (ret)
		return ret;
	pthread_mutex_lock(&w->lock);
	if (index >= w->slot_cap) {
		size_t cap = w->slot_cap ? w->slot_cap : 64;

		while (cap <= index)
			cap *= 2;
		s = realloc(w->slots, cap * sizeof(*s));
		if (!s) {
			pthread_mutex_unlock(&w->lock);
			snprintf(err, err_len, "sim: out of memory for pearl truths");
			return -ENOMEM;
		}
		memset(s + w->slot_cap, 0, (cap - w->slot_cap) * sizeof(*s));
		w->slots = s;
		w->slot_cap = cap;
	}
	s = &w->slots[index];
	if (!s->valid)
		w->pearl_count++;
	s->valid = true;
	s->truth = *truth;
	s->truth.pearl.tables = NULL;
	s->truth.bin = -1;
	s->tables = tables;
	w->seated = true;
	w->seated_index = index;
	pthread_mutex_unlock(&w->lock);
	return 0;
}

int sim_world_eject(struct sim_world *w, int bin, uint64_t *pearl_id)
{
	int ret = -ENOENT;

	pthread_mutex_lock(&w->lock);
	if (w->seated) {
		struct truth_slot *s = &w->slots[w->seated_index];

		s->truth.bin = bin;
		if (pearl_id)
			*pearl_id = s->truth.id;
		w->seated = false;
		ret = 0;
	}
	pthread_mutex_unlock(&w->lock);
	return ret;
}

int sim_world_pearl_count(struct sim_world *w)
{
	int n;

	pthread_mutex_lock(&w->lock);
	n = w->pearl_count;
	pthread_mutex_unlock(&w->lock);
	return n;
}

int sim_world_truth(struct sim_world *w, uint64_t pearl_id, struct sim_pearl_truth *truth)
{
	int ret = -ENOENT;

	pthread_mutex_lock(&w->lock);
	if (pearl_id >= 1 && pearl_id - 1 < w->slot_cap && w->slots[pearl_id - 1].valid) {
		*truth = w->slots[pearl_id - 1].truth;
		ret = 0;
	}
	pthread_mutex_unlock(&w->lock);
	return ret;
}

void sim_world_view(struct sim_world *w, struct sim_view *view)
{
	pthread_mutex_lock(&w->lock);
	view->pearl_present = w->seated;
	if (w->seated) {
		view->truth = w->slots[w->seated_index].truth;
		view->tables = w->slots[w->seated_index].tables;
	} else {
		memset(&view->truth, 0, sizeof(view->truth));
		view->tables = NULL;
	}
	memcpy(view->power, w->power, sizeof(w->power));
	pthread_mutex_unlock(&w->lock);
}
