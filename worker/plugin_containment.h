// How a plugin host keeps what its plugin starts from outliving it
// (worker/plugin_sandbox.h): the first thing a host process does.
//
// The process the worker spawned becomes the host's *supervisor*, which runs
// no plugin code; the plugin runs in a *server* process below it:
//
//   supervisor            the pid the worker knows; a subreaper
//     init                PID 1 of a new PID namespace (namespaces only)
//       server            loads the plugin, describes or serves it
//         ...             whatever the plugin starts (fork() in step(), say)
//
// With a PID namespace (CLONE_NEWPID; without CAP_SYS_ADMIN, a new user
// namespace with it, the host keeping its uid and gid) the kernel kills every
// process of the namespace when its init ends, and init ends when the server
// does (or when the supervisor dies: PR_SET_PDEATHSIG). Without namespaces
// (unshare refused, e.g. by a container's seccomp profile, or
// RPGPE_PLUGIN_CONTAINMENT=subreaper in the environment, for tests) the
// supervisor, a subreaper (PR_SET_CHILD_SUBREAPER) that every orphan of the
// host is handed to, SIGKILLs its descendants until none is left. Either
// way the supervisor exits only once every process below it is gone, with
// the server's wait status as its own (a server killed by SIGSEGV makes the
// supervisor die of SIGSEGV, without a core dump: the server's own is the one).
//
// The supervisor ends on SIGTERM too, after SIGKILLing the server and all
// below it (dying of SIGKILL itself): what the worker sends to stop a host,
// and what the supervisor gets when the worker dies (PR_SET_PDEATHSIG), also
// by SIGKILL. Only a SIGKILL of the supervisor itself skips that: in a
// namespace init then dies with it and takes everything along; without one,
// what the plugin started is left to the machine's init.
#ifndef RPGPE_WORKER_PLUGIN_CONTAINMENT_H_
#define RPGPE_WORKER_PLUGIN_CONTAINMENT_H_

#include <string>

namespace rpgpe {

// Sets up the tree above (forks). Returns only in the server, with its
// signal mask empty, its parent's death signal set (SIGKILL), and a
// description of the containment in effect for the worker's log ("a PID
// namespace per host", ...). The supervisor and init never return. A worker
// already gone (the host socket, fd 3, hung up) ends the process at once.
// REQUIRES: called first thing, while the process has one thread; fds 0-3
// are the host's (/dev/null, the output pipe twice, the socket).
std::string ContainPluginHost();

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_CONTAINMENT_H_
