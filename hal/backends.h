/* Every backend's ops table; hal/hal.c names them in one place. */
#ifndef PEARLRIG_HAL_BACKENDS_H
#define PEARLRIG_HAL_BACKENDS_H

#include "hal.h"

extern const struct lights_ops lights_gpiod_ops;   /* hal/lights_gpiod.c */
extern const struct lights_ops lights_sim_ops;     /* sim/lights_sim.c */
extern const struct camera_ops camera_v4l2_ops;    /* hal/camera_v4l2.c */
extern const struct camera_ops camera_libcamera_ops; /* hal/camera_libcamera.c + .cpp shim */
extern const struct camera_ops camera_sim_ops;     /* sim/camera_sim.c */
extern const struct feeder_ops feeder_gpiod_ops;   /* hal/feeder_gpiod.c */
extern const struct feeder_ops feeder_sim_ops;     /* sim/feeder_sim.c */

#endif
