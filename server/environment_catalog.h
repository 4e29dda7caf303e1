// Which environment descriptor a job is resolved against, and which workers
// may run it.
//
// The coordinator never runs an environment: it sizes a job's policy and
// checks its parameters from the descriptor that workers announced in their
// hello (worker_registry.h's catalog). A build is (name, version,
// fingerprint, digest): the fingerprint hashes what the worker's rollouts
// compute, the digest (computed by the coordinator) everything it takes from
// the descriptor (environment_fingerprint.h), so a worker announcing a
// descriptor unlike its peers' is simply another build. A job runs only on
// workers offering its build, so that its history is the same whichever of
// them evaluates what.
//
// Which build a new job gets, among those of its name (and of its pinned
// version and fingerprint, when it pins them) that workers not in quarantine
// offer (ChooseOffer):
//   1. a build offered by two or more identities beats one offered by a
//      single identity (one identity, whatever its standing, never decides
//      alone against others);
//   2. then the most identities in good standing (past their probation,
//      worker_registry.h);
//   3. then the most identities.
// When two builds are still level, nothing can tell them apart: the job is
// refused (FailedPrecondition listing each build with its workers) until the
// operator pins one (--env-fingerprint, --env-version) or evicts workers
// (`rpgpe workers --evict`). So a lone worker announcing another build of lq
// (a poisoned descriptor, another fingerprint) neither rewrites nor blocks
// the jobs of lq offered by two honest identities.
#ifndef RPGPE_SERVER_ENVIRONMENT_CATALOG_H_
#define RPGPE_SERVER_ENVIRONMENT_CATALOG_H_

#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/environment.h"
#include "service/worker_info.h"

namespace rpgpe {

// Finds the descriptor of environment `name` (at `version` and with
// `fingerprint`, or any when empty) that a new job is resolved against.
// NotFound when none is offered, with a message naming env.name (or
// env.version, env.fingerprint) and what is offered instead;
// FailedPrecondition naming env.name when the rule above cannot choose
// among several builds, listing each with its workers.
using EnvironmentLookup = std::function<absl::StatusOr<EnvironmentInfo>(
    const std::string& name, const std::string& version, const std::string& fingerprint)>;

// The lookup over a catalog (WorkerRegistry::Catalog, one entry per build).
absl::StatusOr<EnvironmentInfo> ChooseOffer(const std::vector<EnvironmentOffer>& catalog,
                                            const std::string& name, const std::string& version,
                                            const std::string& fingerprint = "");

// The lookup over EnvironmentRegistry::Global() (descriptors without a
// fingerprint): what a job manager without workers, as in tests, runs.
EnvironmentLookup LocalEnvironmentLookup();

// Whether a worker's offer can run a job bound to `wanted`: same name and
// version, the same fingerprint unless `wanted` has none (a spec bound to a
// local descriptor), and the same digest unless `wanted` has none (a job
// stored before digests existed).
bool OfferMatches(const EnvironmentInfo& offer, const EnvironmentInfo& wanted);

// "lq version 1 (p1:0123456789abcdef, descriptor d1:0123456789abcdef)".
std::string DescribeBuild(const EnvironmentInfo& env);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_ENVIRONMENT_CATALOG_H_
