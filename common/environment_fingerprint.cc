#include "common/environment_fingerprint.h"

#include <algorithm>
#include <bit>
#include <memory>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/environment.h"
#include "common/random.h"

namespace rpgpe {

absl::StatusOr<std::vector<RolloutResult>> FingerprintProbeResults(const std::string& env_name) {
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(env_name);
  if (!info.ok()) return info.status();
  std::vector<RolloutResult> results;
  for (uint64_t p = 0; p < 2; ++p) {
    RolloutProblem problem;
    problem.env = EnvSpec{env_name, info->DefaultParams()};
    if (p == 1) {
      problem.policy.kind = "mlp";
      problem.policy.hidden = {4};
    }
    problem.horizon = std::min(info->defaults.horizon, 50);
    problem.discount = info->defaults.discount;
    problem.seed = kFingerprintSeed;
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
    if (!runner.ok()) return runner.status();
    Eigen::VectorXd theta((*runner)->num_params());
    for (uint64_t k = 0; k < kFingerprintSamplesPerPolicy; ++k) {
      RandomStream noise(kFingerprintSeed, p, k, StreamId::kParameterNoise);
      for (Eigen::Index j = 0; j < theta.size(); ++j) theta[j] = 0.5 * noise.Normal();
      RandomStream rollout(
          kFingerprintSeed, p, k,
          k + 1 < kFingerprintSamplesPerPolicy ? StreamId::kRollout : StreamId::kTestRollout);
      absl::StatusOr<RolloutResult> result = (*runner)->Run(theta, rollout);
      if (!result.ok()) return result.status();
      results.push_back(*result);
    }
  }
  return results;
}

std::string FingerprintOf(const std::vector<RolloutResult>& results) {
  uint64_t hash = 0xcbf29ce484222325ull;  // FNV-1a 64 offset basis
  auto mix = [&hash](uint64_t value, int bytes) {
    for (int b = 0; b < bytes; ++b) {
      hash ^= (value >> (8 * b)) & 0xffu;
      hash *= 0x100000001b3ull;  // FNV prime
    }
  };
  for (const RolloutResult& r : results) {
    mix(std::bit_cast<uint64_t>(r.ret), 8);
    mix(static_cast<uint32_t>(r.steps), 4);
  }
  return absl::StrFormat("p1:%016x", hash);
}

absl::StatusOr<std::string> EnvironmentFingerprint(const std::string& env_name) {
  absl::StatusOr<std::vector<RolloutResult>> results = FingerprintProbeResults(env_name);
  if (!results.ok()) return results.status();
  return FingerprintOf(*results);
}

absl::StatusOr<std::vector<EnvironmentInfo>> FingerprintedCatalog() {
  std::vector<EnvironmentInfo> catalog;
  for (const std::string& name : EnvironmentRegistry::Global().Names()) {
    absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(name);
    if (!info.ok()) return info.status();
    absl::StatusOr<std::string> fingerprint = EnvironmentFingerprint(name);
    if (!fingerprint.ok()) {
      return absl::Status(
          fingerprint.status().code(),
          absl::StrCat("fingerprinting ", name, ": ", fingerprint.status().message()));
    }
    info->fingerprint = *fingerprint;
    catalog.push_back(*std::move(info));
  }
  return catalog;
}

}  // namespace rpgpe
