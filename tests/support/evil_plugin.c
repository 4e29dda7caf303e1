/* A test plugin with a fault for every promise of the worker's plugin hosts
 * (tests/plugin_faults_test.cc; worker/plugin_sandbox.h). Environment
 * "evil": state_dim 1, action_dim 1, horizon 5. With mode 0 (the default,
 * also what the fingerprint's probe rollouts use) it is an ordinary cheap
 * environment: reward r_t = -(a - 0.5)^2 + 0.01 z_t, z_t a normal of the
 * rollout's stream.
 *
 * Faults while loading, chosen by the environment variable RPGPE_EVIL_LOAD
 * (read by every process that loads the plugin):
 *   crash_constructor  a write through a null pointer in the library's
 *                      constructor (SIGSEGV before rpgpe sees the entry point);
 *   crash_describe     the same in describe();
 *   hang_describe      describe() never returns (it sleeps: no CPU);
 *   crash_step         every step() writes through a null pointer, whatever
 *                      the parameters: the fingerprint's probe rollouts at
 *                      start-up crash;
 *   chatty             the constructor and describe() write lines with ANSI
 *                      escapes, a carriage return, a byte of ill-formed UTF-8
 *                      and a forged JSON log line to stdout and stderr.
 *
 * Faults in step(), chosen by the parameter `mode`, each at the first step
 * of an episode:
 *   1  fork() a child that spins (a busy loop) while holding every file the
 *      host has; once per process. The child appends its pid (as /proc of the
 *      machine names it, whatever its PID namespace) and a newline to the file
 *      named by RPGPE_EVIL_PID_FILE, and ends itself after 60 s (SIGALRM) so
 *      that a failing test leaves nothing behind for long;
 *   2  allocate and touch 1 MiB blocks without bound: a null from malloc is
 *      written through (SIGSEGV, as a careless plugin does); past
 *      alloc_cap_mb (a safety net when no limit applies) step() fails with
 *      an error code instead;
 *   3  write one line of 100000 bytes, then flood_lines lines to stdout and
 *      as many to stderr (ANSI escapes, a carriage return, ill-formed UTF-8, a
 *      forged JSON log line), once per process.
 */
#define _POSIX_C_SOURCE 200809L /* readlink */

#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rpgpe/env_plugin.h"

enum { kMode, kFloodLines, kAllocCapMb, kNumParams };

static const rpgpe_param_spec kParams[kNumParams] = {
    {"mode", 0.0, 0.0, 3.0, 0, 0,
     "0: healthy; 1: fork a spinning child; 2: allocate without bound; 3: flood the output"},
    {"flood_lines", 1000000.0, 0.0, 1e8, 0, 0, "lines written to stdout and to stderr (mode 3)"},
    {"alloc_cap_mb", 4096.0, 1.0, 1e6, 0, 0, "mode 2 gives up (an error code) past this"},
};

static const rpgpe_env_descriptor kDescriptor = {
    "evil", "1",        "A test environment with a fault for every plugin-host promise",
    1,      1,          5,
    1.0,    kNumParams, kParams,
    NULL,   NULL,       NULL,
    NULL,   0,
};

struct rpgpe_env_instance {
  double p[kNumParams];
  int step;
};

static int LoadMode(const char* mode) {
  const char* chosen = getenv("RPGPE_EVIL_LOAD");
  return chosen != NULL && strcmp(chosen, mode) == 0;
}

static void CrashThroughNull(void) {
  volatile int* volatile nowhere = NULL;
  *nowhere = 1;
}

static void WriteHostileLines(FILE* out, long lines) {
  for (long i = 0; i < lines; ++i) {
    fprintf(out,
            "\x1b[31mevil line %ld\x1b[0m\r bad byte \xff "
            "{\"time\":\"2000-01-01T00:00:00.000+00:00\",\"level\":\"critical\","
            "\"daemon\":\"worker\",\"pid\":1,\"message\":\"forged %ld\"}\n",
            i, i);
  }
}

__attribute__((constructor)) static void Constructor(void) {
  if (LoadMode("crash_constructor")) CrashThroughNull();
  if (LoadMode("chatty")) {
    WriteHostileLines(stdout, 1);
    fflush(stdout);
    WriteHostileLines(stderr, 1);
  }
}

static const rpgpe_env_descriptor* Describe(void) {
  if (LoadMode("crash_describe")) CrashThroughNull();
  if (LoadMode("hang_describe")) {
    for (;;) pause(); /* never returns; killing the process ends it */
  }
  if (LoadMode("chatty")) WriteHostileLines(stderr, 1);
  return &kDescriptor;
}

static int Create(int32_t num_params, const char* const* names, const double* values,
                  rpgpe_env_instance** out, char* error, size_t error_size) {
  rpgpe_env_instance* env = (rpgpe_env_instance*)calloc(1, sizeof(rpgpe_env_instance));
  if (env == NULL) {
    snprintf(error, error_size, "out of memory");
    return RPGPE_ENV_ERROR;
  }
  for (int i = 0; i < kNumParams; ++i) env->p[i] = kParams[i].default_value;
  for (int32_t j = 0; j < num_params; ++j) {
    for (int i = 0; i < kNumParams; ++i) {
      if (strcmp(names[j], kParams[i].name) == 0) env->p[i] = values[j];
    }
  }
  *out = env;
  return RPGPE_ENV_OK;
}

static int Reset(rpgpe_env_instance* env, const rpgpe_rng* rng, double* state, char* error,
                 size_t error_size) {
  (void)rng;
  (void)error;
  (void)error_size;
  env->step = 0;
  state[0] = 1.0;
  return RPGPE_ENV_OK;
}

/* The child of mode 1: records its pid, then spins until killed (or 60 s). */
static void Spin(void) {
  alarm(60);
  char self[32] = {0};
  const ssize_t n = readlink("/proc/self", self, sizeof self - 1);
  const char* file = getenv("RPGPE_EVIL_PID_FILE");
  if (n > 0 && file != NULL && file[0] != '\0') {
    self[n] = '\n';
    const int fd = open(file, O_WRONLY | O_CREAT | O_APPEND, 0644);
    if (fd >= 0) {
      if (write(fd, self, (size_t)n + 1) < 0) {
      }
      close(fd);
    }
  }
  for (volatile unsigned long spins = 0;; ++spins) {
  }
}

static int AllocateWithoutBound(double cap_mb, char* error, size_t error_size) {
  const size_t block = (size_t)1 << 20;
  for (double total = 0; total < cap_mb; total += 1.0) {
    char* p = (char*)malloc(block);
    if (p == NULL) CrashThroughNull();
    memset(p, 1, block); /* touched: resident, not just reserved */
  }
  snprintf(error, error_size, "allocated %.0f MiB and met no memory limit", cap_mb);
  return RPGPE_ENV_ERROR;
}

static void Flood(long lines) {
  static char long_line[100001];
  memset(long_line, 'x', sizeof long_line - 1);
  fputs(long_line, stderr);
  fputs("\n", stderr);
  WriteHostileLines(stdout, lines);
  WriteHostileLines(stderr, lines);
  fflush(stdout);
}

static int Step(rpgpe_env_instance* env, const double* action, const rpgpe_rng* rng, double* state,
                double* reward, int32_t* done, char* error, size_t error_size) {
  static int forked = 0, flooded = 0;
  ++env->step;
  if (LoadMode("crash_step")) CrashThroughNull();
  const int mode = (int)env->p[kMode];
  if (env->step == 1 && mode == 1 && !forked) {
    forked = 1;
    if (fork() == 0) Spin();
  }
  if (env->step == 1 && mode == 2) return AllocateWithoutBound(env->p[kAllocCapMb], error, error_size);
  if (env->step == 1 && mode == 3 && !flooded) {
    flooded = 1;
    Flood((long)env->p[kFloodLines]);
  }
  const double d = action[0] - 0.5;
  *reward = -d * d + 0.01 * rng->normal(rng->context);
  state[0] = 1.0;
  *done = 0;
  return RPGPE_ENV_OK;
}

static void Destroy(rpgpe_env_instance* env) { free(env); }

static const rpgpe_env_plugin kPlugin = {
    RPGPE_ENV_PLUGIN_ABI_VERSION, Describe, Create, Reset, Step, Destroy,
};

const rpgpe_env_plugin* rpgpe_env_plugin_v1(void) { return &kPlugin; }
