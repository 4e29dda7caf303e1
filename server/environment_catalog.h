// Which environment descriptor a job is resolved against, and which workers
// may run it.
//
// The coordinator never runs an environment: it sizes a job's policy and
// checks its parameters from the descriptor that workers announced in their
// hello (worker_registry.h's catalog). A new job is resolved against the one
// build of its environment that the live workers offer; it then runs only on
// workers whose offer has the same name, version and fingerprint
// (environment_fingerprint.h), so that its history is the same whichever of
// them evaluates what.
#ifndef RPGPE_SERVER_ENVIRONMENT_CATALOG_H_
#define RPGPE_SERVER_ENVIRONMENT_CATALOG_H_

#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/environment.h"
#include "service/worker_info.h"

namespace rpgpe {

// Finds the descriptor of environment `name` (at `version`, or any version
// when empty) that a new job is resolved against. NotFound when none is
// offered, with a message naming env.name (or env.version) and what is
// offered instead; FailedPrecondition naming env.name when several builds
// (versions, or fingerprints of one version) are offered, listing each with
// its workers.
using EnvironmentLookup = std::function<absl::StatusOr<EnvironmentInfo>(
    const std::string& name, const std::string& version)>;

// The lookup over a catalog (WorkerRegistry::Catalog, one entry per name,
// version and fingerprint).
absl::StatusOr<EnvironmentInfo> ChooseOffer(const std::vector<EnvironmentOffer>& catalog,
                                            const std::string& name, const std::string& version);

// The lookup over EnvironmentRegistry::Global() (descriptors without a
// fingerprint): what a job manager without workers, as in tests, runs.
EnvironmentLookup LocalEnvironmentLookup();

// Whether a worker's offer can run a job bound to `wanted`: same name and
// version, and the same fingerprint unless `wanted` has none (a spec bound
// to a local descriptor).
bool OfferMatches(const EnvironmentInfo& offer, const EnvironmentInfo& wanted);

// "lq version 1 (p1:0123456789abcdef)".
std::string DescribeBuild(const EnvironmentInfo& env);

}  // namespace rpgpe

#endif  // RPGPE_SERVER_ENVIRONMENT_CATALOG_H_
