/* Wavelength grids: the sampling every spectrum in Pearlrig is stored on. */
#ifndef PEARLRIG_SPECTRUM_H
#define PEARLRIG_SPECTRUM_H

/* Uniform grid start_nm, start_nm + step_nm, ... (count samples). */
struct wavelength_grid {
	double start_nm;
	double step_nm;
	int count;
};

/* Grid from start to stop inclusive (stop is kept when (stop-start)/step is an integer to
 * within 1e-9; otherwise the last sample is the one below stop). Returns 0, or -EINVAL when
 * start/stop/step are not finite, step <= 0, start > stop or start <= 0. */
int wavelength_grid_init(struct wavelength_grid *grid, double start_nm, double stop_nm,
			 double step_nm);

static inline double wavelength_grid_nm(const struct wavelength_grid *grid, int i)
{
	return grid->start_nm + grid->step_nm * i;
}

#endif
