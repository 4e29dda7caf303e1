// Copyright 2026 The rpgpe Authors.
//
// Forks that AddressSanitizer survives, for the SDK's rollout pools (python/rpgpe/_pool.py).
//
// Debian's libgrpc 1.51 registers fork handlers for its event engine at the first grpc_init,
// whether or not GRPC_ENABLE_FORK_SUPPORT is set: each fork of a process with live gRPC objects
// stops the engine's threads (named "event_engine" and "timer_manager") in the prepare handler
// and starts new ones in both processes afterwards. gRPC's handler returns when its threads have
// said they stop, not when they are gone, so they are still exiting (returning their allocator
// caches) as fork() copies the process. glibc's malloc is fork-safe (fork takes its locks), but
// GCC 12's AddressSanitizer allocator is not (LLVM locks it around fork from release 17): a
// child can start with an allocator mutex copied held and block on its first allocation for
// ever. That hung the sanitized Python suite (a pool's zygote, forked from a process with a
// Client, forking rollout processes).
//
// InstallSanitizerForkGuard() registers, in sanitized builds only (RPGPE_SANITIZED), a fork
// prepare handler that waits (at most 2 s) until no thread of the process has one of those two
// names, so that what fork() copies has no exiting gRPC thread. Prepare handlers run in the
// reverse order of their registration, so it must be installed before gRPC's: before the first
// gRPC object of the process (rpgpe/__init__.py imports this module first when the process runs
// under AddressSanitizer). In other builds it does nothing.

#ifndef RPGPE_PYTHON_CORE_FORK_GUARD_H_
#define RPGPE_PYTHON_CORE_FORK_GUARD_H_

namespace rpgpe::python {

// Returns true when the guard is (now or already) installed; false in builds without
// sanitizers, or when gRPC's threads already run (its handler is registered before ours
// would be, so the guard would wait for threads that have not been told to stop).
bool InstallSanitizerForkGuard();

}  // namespace rpgpe::python

#endif  // RPGPE_PYTHON_CORE_FORK_GUARD_H_
