#include "signals.h"

#include <errno.h>
#include <string.h>

volatile sig_atomic_t signals_stop_requested;

static void on_stop_signal(int sig)
{
	signals_stop_requested = sig;
}

int signals_install(void)
{
	struct sigaction sa;

	memset(&sa, 0, sizeof(sa));
	sa.sa_handler = on_stop_signal;
	sigemptyset(&sa.sa_mask);
	sa.sa_flags = 0; /* no SA_RESTART: a blocking call returns EINTR and we look at the flag */
	if (sigaction(SIGINT, &sa, NULL) || sigaction(SIGTERM, &sa, NULL))
		return -errno;
	return 0;
}
