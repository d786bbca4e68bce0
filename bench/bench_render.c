/* Renderer speed, as issue #3 asks: 512 × 512, four lights, all components, tables prepared,
 * on every core (median of 21 frames); the source paper's 100 × 100 case beside it (its
 * 1997 SGI Power Onyx took seconds); one core for the ratio; and the cold table build. */
#include <omp.h>
#include <stdio.h>

#include "bench_util.h"
#include "nacre.h"
#include "render.h"

#define FRAMES 21

static double frame_ms(struct render_scene *scene, int size)
{
	struct render_context *ctx;
	struct render_output out;
	double t[FRAMES];

	scene->camera.width = scene->camera.height = size;
	if (render_prepare(scene, &ctx) || render_output_init(&out, scene))
		return -1.0;
	render_components(ctx, &out); /* warm-up */
	for (int f = 0; f < FRAMES; f++) {
		double t0 = bench_now_s();

		render_components(ctx, &out);
		t[f] = bench_now_s() - t0;
	}
	render_output_free(&out);
	render_context_free(ctx);
	return 1e3 * bench_median(t, FRAMES);
}

int main(void)
{
	static const double lights[4][2] = { { 45, 30 }, { 135, 45 }, { 225, 60 }, { 315, 20 } };
	struct render_scene scene;
	struct nacre nacre;
	struct nacre_table_spec spec;
	struct nacre_tables tables;
	int threads = omp_get_max_threads();
	double t0, cold_s, full_ms, small_ms, one_core_ms, prepare_ms;

	nacre_default(&nacre);
	nacre_table_spec_default(&spec);
	t0 = bench_now_s();
	if (nacre_tables_build(&nacre, &spec, &tables))
		return 1;
	cold_s = bench_now_s() - t0;

	render_scene_default(&scene);
	scene.pearl.tables = &tables;
	scene.light_count = 4;
	for (int i = 0; i < 4; i++) {
		scene.lights[i].az_deg = lights[i][0];
		scene.lights[i].el_deg = lights[i][1];
		scene.lights[i].power = 0.5;
	}
	{
		struct render_context *ctx;
		double t[FRAMES];

		for (int f = 0; f < FRAMES; f++) {
			t0 = bench_now_s();
			render_prepare(&scene, &ctx);
			t[f] = bench_now_s() - t0;
			render_context_free(ctx);
		}
		prepare_ms = 1e3 * bench_median(t, FRAMES);
	}
	full_ms = frame_ms(&scene, 512);
	small_ms = frame_ms(&scene, 100);
	omp_set_num_threads(1);
	one_core_ms = frame_ms(&scene, 512);
	omp_set_num_threads(threads);

	printf("render: four lights, all six components and the composite, tables prepared\n");
	printf("  512 x 512, %d threads                   median %8.2f ms\n", threads, full_ms);
	printf("  512 x 512, 1 thread                    median %8.2f ms  (%.2fx on %d)\n",
	       one_core_ms, one_core_ms / full_ms, threads);
	printf("  100 x 100 (the paper's case), %d threads median %8.3f ms  (1997: seconds)\n",
	       threads, small_ms);
	printf("  render_prepare (lookup tables)         median %8.3f ms\n", prepare_ms);
	printf("  nacre tables from cold, %d threads      once   %8.2f s\n", threads, cold_s);
	nacre_tables_free(&tables);
	return 0;
}
