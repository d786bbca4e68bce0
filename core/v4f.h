/* Four floats at a time (GCC's vector extension; SSE's square root and maximum where the
 * target has them), for the fit's passes over its rows. */
#ifndef PEARLRIG_V4F_H
#define PEARLRIG_V4F_H

#include <math.h>
#include <string.h>
#if defined(__SSE__)
#include <xmmintrin.h>
#endif

typedef float v4f __attribute__((vector_size(16)));

static inline v4f v4f_load(const float *p)
{
	v4f v;

	memcpy(&v, p, sizeof(v));
	return v;
}

static inline void v4f_store(float *p, v4f v)
{
	memcpy(p, &v, sizeof(v));
}

static inline v4f v4f_set1(double x)
{
	float y = (float)x;

	return (v4f){ y, y, y, y };
}

static inline double v4f_sum(v4f v)
{
	return ((double)v[0] + v[1]) + ((double)v[2] + v[3]);
}

static inline v4f v4f_sqrt(v4f v)
{
#if defined(__SSE__)
	return (v4f)_mm_sqrt_ps((__m128)v);
#else
	for (int q = 0; q < 4; q++)
		v[q] = sqrtf(v[q]);
	return v;
#endif
}

static inline v4f v4f_max(v4f a, v4f b)
{
#if defined(__SSE__)
	return (v4f)_mm_max_ps((__m128)a, (__m128)b);
#else
	for (int q = 0; q < 4; q++)
		a[q] = fmaxf(a[q], b[q]);
	return a;
#endif
}

#endif
