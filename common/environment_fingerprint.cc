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

namespace {

// FNV-1a 64 over a canonical byte stream (DescriptorDigest's encoding).
class DigestWriter {
 public:
  void Bytes(const void* data, size_t size) {
    const auto* bytes = static_cast<const unsigned char*>(data);
    for (size_t i = 0; i < size; ++i) {
      hash_ ^= bytes[i];
      hash_ *= 0x100000001b3ull;  // FNV prime
    }
  }
  void U64(uint64_t value) {
    for (int b = 0; b < 8; ++b) {
      const unsigned char byte = (value >> (8 * b)) & 0xffu;
      Bytes(&byte, 1);
    }
  }
  void Double(double value) { U64(std::bit_cast<uint64_t>(value)); }
  void String(const std::string& text) {
    U64(text.size());
    Bytes(text.data(), text.size());
  }
  void Doubles(const std::vector<double>& values) {
    U64(values.size());
    for (double v : values) Double(v);
  }
  uint64_t hash() const { return hash_; }

 private:
  uint64_t hash_ = 0xcbf29ce484222325ull;  // FNV-1a 64 offset basis
};

}  // namespace

bool IsFingerprint(absl::string_view text) {
  const size_t colon = text.find(':');
  if (text.size() < 2 || text[0] != 'p' || colon == absl::string_view::npos || colon < 2 ||
      text.size() - colon - 1 != 16) {
    return false;
  }
  const auto digit = [](char c) { return c >= '0' && c <= '9'; };
  const auto hex = [&](char c) { return digit(c) || (c >= 'a' && c <= 'f'); };
  return std::all_of(text.begin() + 1, text.begin() + colon, digit) &&
         std::all_of(text.begin() + colon + 1, text.end(), hex);
}

std::string DescriptorDigest(const EnvironmentInfo& info) {
  DigestWriter w;
  w.String(info.name);
  w.String(info.version);
  w.U64(info.params.size());
  for (const EnvParam& p : info.params) {
    w.String(p.name);
    w.Double(p.default_value);
    w.Double(p.min);
    w.Double(p.max);
    w.U64(p.min_exclusive);
    w.U64(p.max_exclusive);
  }
  w.U64(static_cast<uint64_t>(static_cast<int64_t>(info.defaults.horizon)));
  w.Double(info.defaults.discount);
  w.String(info.defaults.features);
  w.U64(info.defaults.bias);
  w.U64(info.defaults.default_rbf_centers.size());
  for (const std::vector<double>& grid : info.defaults.default_rbf_centers) w.Doubles(grid);
  w.U64(static_cast<uint64_t>(static_cast<int64_t>(info.state_dim)));
  w.U64(static_cast<uint64_t>(static_cast<int64_t>(info.action_dim)));
  w.Doubles(info.observation_low);
  w.Doubles(info.observation_high);
  w.Double(info.reward_min);
  w.Double(info.reward_max);
  // Hashed only when declared, so that every descriptor from before these
  // fields keeps its digest (and the jobs stored with it still match).
  if (info.declares_actions()) {
    w.String("actions");
    w.Doubles(info.action_low);
    w.Doubles(info.action_high);
    w.U64(static_cast<uint64_t>(static_cast<int64_t>(info.discrete_actions)));
  }
  return absl::StrFormat("d1:%016x", w.hash());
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
