// The plugin host process (worker/plugin_sandbox.h): rpgpe-worker re-executed
// by a worker as
//
//   rpgpe-worker --plugin-host [--describe] [--memory-limit-mb MB] --plugin PATH...
//
// with fd 3 a socket to the worker (worker/plugin_protocol.h) and its stdout
// and stderr a pipe the worker logs (worker/plugin_output.h). It contains
// itself first (worker/plugin_containment.h), then, in the server process,
// limits its memory to MB MiB (0: no limit) and loads the plugins:
//   --describe  loads the one plugin, sends its descriptor and the
//               fingerprint of its probe rollouts, and exits (0, also after
//               sending the loader's or the probes' error);
//   otherwise   serves chunk requests of the plugins' environments until the
//               socket closes (exit 0); a plugin that does not load ends the
//               host with status 1 and the loader's message on stderr.
//
// The memory limit: RLIMIT_AS of MB MiB, inherited by what the plugin
// starts. In an AddressSanitizer build, whose shadow memory reserves
// terabytes of address space (RLIMIT_AS would refuse it), a thread of the
// server instead reads its resident memory every 10 ms and SIGKILLs the
// server past MB MiB, saying so on stderr; what the plugin starts is not
// limited there.
#ifndef RPGPE_WORKER_PLUGIN_HOST_H_
#define RPGPE_WORKER_PLUGIN_HOST_H_

namespace rpgpe {

// Whether this build has AddressSanitizer (the memory limit's mechanism).
#if defined(__SANITIZE_ADDRESS__)
inline constexpr bool kAddressSanitizerBuild = true;
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
inline constexpr bool kAddressSanitizerBuild = true;
#else
inline constexpr bool kAddressSanitizerBuild = false;
#endif
#else
inline constexpr bool kAddressSanitizerBuild = false;
#endif

// The host's main: argv[1] is "--plugin-host". Returns the exit code (2 for
// arguments it does not understand: the worker starts it, not a person).
int PluginHostMain(int argc, char** argv);

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_HOST_H_
