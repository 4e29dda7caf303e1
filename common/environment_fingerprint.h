// A fingerprint of what an environment computes, so that a job only ever
// runs on workers that compute the same thing (docs/environments.md).
//
// The fingerprint is a hash of the returns and step counts of a fixed probe
// set of rollouts run through rpgpe's own rollout code (policy evaluation
// included): two builds, libms, compilers or language ports of one
// environment get the same fingerprint when, and in practice only when, they
// produce the same bits. A worker computes it for every environment it
// offers and announces it when it joins; the coordinator records the one a
// job was resolved against and dispatches only to workers that match.
//
// Probe set "p1" (the Python SDK computes the same; change both or neither):
//   policies   p = 0: the environment's default linear policy;
//              p = 1: an MLP with one hidden layer of 4 tanh units on the
//                     default features, linear output;
//   problem    default parameters, horizon min(default horizon, 50), default
//              discount, seed kFingerprintSeed;
//   samples    k = 0..8: theta_j = 0.5 z_j with z from the stream
//              (kFingerprintSeed, p, k, kParameterNoise); the rollout draws
//              from (kFingerprintSeed, p, k, kRollout) for k < 8 and from
//              (..., kTestRollout) for k = 8 (test episodes may differ);
//   hash       FNV-1a 64 over, per rollout in order, the 8 little-endian
//              bytes of the return's bits and the 4 of its step count.
// The result reads "p1:" followed by 16 lower-case hex digits.
#ifndef RPGPE_COMMON_ENVIRONMENT_FINGERPRINT_H_
#define RPGPE_COMMON_ENVIRONMENT_FINGERPRINT_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/environment.h"
#include "common/rollout.h"

namespace rpgpe {

inline constexpr uint64_t kFingerprintSeed = 0x7270677065ull;  // "rpgpe"
inline constexpr int kFingerprintSamplesPerPolicy = 9;

// The probe rollouts' results, policy 0 first (2 x 9 results).
absl::StatusOr<std::vector<RolloutResult>> FingerprintProbeResults(const std::string& env_name);

// "p1:" + FNV-1a 64 of the probe results, in hex.
std::string FingerprintOf(const std::vector<RolloutResult>& results);

// FingerprintOf(FingerprintProbeResults(env_name)), for an environment of
// EnvironmentRegistry::Global(). Errors as RolloutRunner::Create and Run.
absl::StatusOr<std::string> EnvironmentFingerprint(const std::string& env_name);

// Whether `text` has a fingerprint's form: "p", a probe-set number, ":" and
// 16 lower-case hex digits (e.g. "p1:0123456789abcdef").
bool IsFingerprint(absl::string_view text);

// The descriptor digest: "d1:" + 16 lower-case hex digits of FNV-1a 64 over
// everything the coordinator takes from a descriptor: name, version, every
// parameter (name, default, bounds and their exclusivity, in order), the
// defaults (horizon, discount, features, bias, RBF grids), the dimensions,
// the observation bounds, the reward range and, only when the environment
// declares them (EnvironmentInfo::declares_actions), the string "actions",
// the action bounds and discrete_actions. Not covered: the description, the parameters'
// docs (text shown to people, never computed with) and the fingerprint
// (compared on its own). Strings are hashed as their 8-byte little-endian
// length then their bytes, numbers as 8 little-endian bytes (doubles by their
// bits, so -0.0 and 0.0 differ), lists as their length then their items.
// Two descriptors that size a policy, resolve a parameter or fill a default
// differently have different digests, so a worker announcing a descriptor
// that differs from its peers' (a poisoned one, say) is simply another build
// (server/environment_catalog.h).
std::string DescriptorDigest(const EnvironmentInfo& info);

// Every environment of EnvironmentRegistry::Global() with its fingerprint,
// sorted by name: what a worker built from this tree offers.
absl::StatusOr<std::vector<EnvironmentInfo>> FingerprintedCatalog();

}  // namespace rpgpe

#endif  // RPGPE_COMMON_ENVIRONMENT_FINGERPRINT_H_
