// rpgpe-dump-numerics: prints, as one JSON document on stdout, the exact bits
// of what the numerical core computes, for the Python SDK's exactness tests
// (tests/python/test_numerics.py compares its port bit for bit):
//   streams      NextU64 / Uniform / Normal draws, and a mixed sequence, of
//                several (seed, iteration, index, stream) cells, incl. high
//                bits of iteration and index;
//   noise        SampleNoise, iid and symmetric, for several cells and d;
//   policies     Policy::Act of linear (identity, with and without bias),
//                rbf and mlp policies of many shapes on given thetas/states;
//   lq           RolloutRunner::EvaluateSample of lq jobs (train and test);
//   fingerprint  the probe results and fingerprint of lq.
// Doubles are printed as 16 hex digits of their bits, u64 values likewise.
#include <Eigen/Core>
#include <bit>
#include <cinttypes>
#include <cstdio>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/rollout.h"
#include "common/search_distribution.h"

namespace rpgpe {
namespace {

using nlohmann::json;

std::string Hex(uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016" PRIx64, v);
  return buf;
}
std::string Hex(double v) { return Hex(std::bit_cast<uint64_t>(v)); }

json HexVector(const Eigen::VectorXd& v) {
  json out = json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) out.push_back(Hex(v[i]));
  return out;
}

struct Cell {
  uint64_t seed, iteration, index;
  uint32_t stream;
};

const std::vector<Cell>& Cells() {
  static const std::vector<Cell> cells = {
      {1, 0, 0, 0},
      {42, 3, 17, 1},
      {0x7270677065ull, 1, 8, 3},
      {0xffffffffffffffffull, 0xffffffffull, 0xfffffffeull, 2},
      {123456789, (1ull << 32) + 5, (1ull << 33) + 7, 4},  // high bits folded
      {9, 100000, 3, 5},
  };
  return cells;
}

json CellJson(const Cell& c) {
  return {{"seed", Hex(c.seed)},
          {"iteration", Hex(c.iteration)},
          {"index", Hex(c.index)},
          {"stream", c.stream}};
}

json Streams() {
  json out = json::array();
  for (const Cell& c : Cells()) {
    json entry = CellJson(c);
    const auto make = [&c] {
      return RandomStream(c.seed, c.iteration, c.index, static_cast<StreamId>(c.stream));
    };
    RandomStream u64 = make();
    json u64s = json::array();
    for (int i = 0; i < 1000; ++i) u64s.push_back(Hex(u64.NextU64()));
    RandomStream uni = make();
    json uniforms = json::array();
    for (int i = 0; i < 1000; ++i) uniforms.push_back(Hex(uni.Uniform()));
    RandomStream nor = make();
    json normals = json::array();
    for (int i = 0; i < 1001; ++i) normals.push_back(Hex(nor.Normal()));
    // Mixed: "n" normal, "u" uniform, "w" NextU64 (the cached sine survives
    // uniform and u64 draws in between).
    const std::string pattern = "nunnwnuwnnnuunwwnnunu";
    RandomStream mix = make();
    json mixed = json::array();
    for (int rep = 0; rep < 20; ++rep) {
      for (char k : pattern) {
        if (k == 'n') mixed.push_back(Hex(mix.Normal()));
        if (k == 'u') mixed.push_back(Hex(mix.Uniform()));
        if (k == 'w') mixed.push_back(Hex(mix.NextU64()));
      }
    }
    entry["u64"] = u64s;
    entry["uniform"] = uniforms;
    entry["normal"] = normals;
    entry["mixed_pattern"] = pattern;
    entry["mixed"] = mixed;
    out.push_back(entry);
  }
  return out;
}

json Noise() {
  json out = json::array();
  const uint64_t seeds[] = {1, 77, 0x7270677065ull};
  const int64_t iterations[] = {0, 5, (int64_t{1} << 32) + 1};
  const int dims[] = {1, 2, 7, 64};
  for (uint64_t seed : seeds) {
    for (int64_t iteration : iterations) {
      for (int d : dims) {
        for (int sampling = 0; sampling < 2; ++sampling) {
          for (uint32_t stream : {0u, 2u}) {
            for (int64_t index = 0; index < 10; ++index) {
              Eigen::VectorXd z(d);
              SampleNoise(seed, iteration, index, static_cast<Sampling>(sampling),
                          static_cast<StreamId>(stream), z);
              out.push_back({{"seed", Hex(seed)},
                             {"iteration", iteration},
                             {"index", index},
                             {"d", d},
                             {"sampling", sampling},
                             {"stream", stream},
                             {"z", HexVector(z)}});
            }
          }
        }
      }
    }
  }
  return out;
}

// A test environment "dump-S-A[-rbf]" with the given dimensions, registered
// for MakePolicy; it is never stepped.
std::string RegisterShape(int state_dim, int action_dim, bool bias, std::string features,
                          std::vector<std::vector<double>> rbf) {
  const std::string name = absl::StrCat("dump-", state_dim, "-", action_dim, "-", features,
                                        bias ? "-bias" : "", "-", rbf.size());
  EnvironmentInfo info;
  info.name = name;
  info.state_dim = state_dim;
  info.action_dim = action_dim;
  info.defaults.features = features;
  info.defaults.bias = bias;
  info.defaults.default_rbf_centers = std::move(rbf);
  EnvironmentRegistry::Global().Register(
      info, [](const EnvSpec&) -> absl::StatusOr<std::unique_ptr<Environment>> {
        return absl::UnimplementedError("dump shapes are never stepped");
      });
  return name;
}

struct PolicyCase {
  int state_dim, action_dim;
  bool bias;
  std::string features;  // "identity" or "rbf"
  std::string kind;      // "linear" or "mlp"
  std::vector<int> hidden;
  double output_tanh_scale;
};

json Policies() {
  std::vector<PolicyCase> cases;
  // Linear identity: every remainder of the packet loops, one and many rows.
  for (int s : {1, 2, 3, 4, 5, 6, 7, 8, 9, 13, 17}) {
    for (int a : {1, 2, 3, 5, 8, 9, 12}) {
      for (bool bias : {false, true}) cases.push_back({s, a, bias, "identity", "linear", {}, 0.0});
    }
  }
  cases.push_back({40, 30, true, "identity", "linear", {}, 0.0});  // > 512: numpy path
  // RBF grids.
  for (int a : {1, 2, 5}) {
    for (bool bias : {false, true}) {
      cases.push_back({2, a, bias, "rbf", "linear", {}, 0.0});
      cases.push_back({1, a, bias, "rbf", "linear", {}, 0.0});
      cases.push_back({3, a, bias, "rbf", "linear", {}, 0.0});
    }
  }
  // MLPs.
  cases.push_back({1, 1, false, "identity", "mlp", {4}, 0.0});
  cases.push_back({1, 1, false, "identity", "mlp", {1}, 0.0});
  cases.push_back({3, 2, true, "identity", "mlp", {5, 3}, 0.0});
  cases.push_back({6, 9, true, "identity", "mlp", {8, 7}, 2.0});
  cases.push_back({4, 1, false, "identity", "mlp", {1, 6, 1}, 0.5});
  cases.push_back({2, 3, true, "rbf", "mlp", {4}, 1.5});
  cases.push_back({20, 30, true, "identity", "mlp", {40, 33}, 0.0});  // numpy path
  cases.push_back({5, 1, false, "identity", "mlp", {2, 3, 4, 5, 6, 7, 8, 9}, 3.0});

  json out = json::array();
  int case_index = 0;
  for (const PolicyCase& pc : cases) {
    std::vector<std::vector<double>> rbf;
    if (pc.features == "rbf") {
      const std::vector<double> grid3 = {-1.0, 0.25, 1.5};
      const std::vector<double> grid4 = {-2.0, -0.5, 0.3, 2.2};
      for (int i = 0; i < pc.state_dim; ++i) rbf.push_back(i % 2 == 0 ? grid3 : grid4);
    }
    const std::string name = RegisterShape(pc.state_dim, pc.action_dim, pc.bias, pc.features, rbf);
    PolicySpec spec;
    spec.kind = pc.kind;
    spec.hidden = pc.hidden;
    spec.output_tanh_scale = pc.output_tanh_scale;
    if (pc.features == "rbf") spec.rbf_width = 0.7;
    absl::StatusOr<std::unique_ptr<Policy>> policy = MakePolicy(spec, name);
    if (!policy.ok()) {
      std::cerr << name << ": " << policy.status() << "\n";
      std::exit(1);
    }
    json entry = {{"state_dim", pc.state_dim},
                  {"action_dim", pc.action_dim},
                  {"bias", pc.bias},
                  {"features", pc.features},
                  {"kind", pc.kind},
                  {"hidden", pc.hidden},
                  {"output_tanh_scale", pc.output_tanh_scale},
                  {"rbf_width", spec.rbf_width},
                  {"rbf_centers", rbf},
                  {"num_params", (*policy)->num_params()}};
    json evals = json::array();
    for (int e = 0; e < 4; ++e) {
      RandomStream rng(2024, case_index, e, StreamId::kEnvironmentSetup);
      Eigen::VectorXd theta((*policy)->num_params());
      for (Eigen::Index j = 0; j < theta.size(); ++j) theta[j] = 0.6 * rng.Normal();
      Eigen::VectorXd state(pc.state_dim);
      for (int j = 0; j < pc.state_dim; ++j) state[j] = 1.3 * rng.Normal();
      if (e == 3) state.setZero();  // zeros: signed-zero handling of the sums
      Eigen::VectorXd action((*policy)->action_dim());
      (*policy)->Act(theta, state, &action);
      evals.push_back({{"theta", HexVector(theta)},
                       {"state", HexVector(state)},
                       {"action", HexVector(action)}});
    }
    entry["evals"] = evals;
    out.push_back(entry);
    ++case_index;
  }
  return out;
}

json LqRollouts() {
  json out = json::array();
  struct LqCase {
    int horizon;
    double discount;
    uint64_t seed;
    std::string kind;
    std::vector<int> hidden;
    double noise, initial_std;
  };
  const std::vector<LqCase> cases = {
      {10, 0.99, 1, "linear", {}, 0.3, 1.0},
      {50, 0.9, 12345, "linear", {}, 0.3, 1.0},
      {20, 1.0, 7, "linear", {}, 1.5, 0.2},
      {30, 0.95, 99, "mlp", {4}, 0.3, 1.0},
  };
  for (const LqCase& c : cases) {
    RolloutProblem problem;
    problem.env = EnvSpec{"lq", {{"noise", c.noise}, {"initial_std", c.initial_std}}};
    problem.policy.kind = c.kind;
    problem.policy.hidden = c.hidden;
    problem.horizon = c.horizon;
    problem.discount = c.discount;
    problem.seed = c.seed;
    absl::StatusOr<std::unique_ptr<RolloutRunner>> runner = RolloutRunner::Create(problem);
    if (!runner.ok()) {
      std::cerr << runner.status() << "\n";
      std::exit(1);
    }
    const int d = (*runner)->num_params();
    SearchDistribution dist{Eigen::VectorXd(d), Eigen::VectorXd(d)};
    for (int j = 0; j < d; ++j) {
      dist.eta[j] = 0.1 * (j + 1) - 0.35;
      dist.tau[j] = 0.5 + 0.05 * j;
    }
    json results = json::array();
    for (int sampling = 0; sampling < 2; ++sampling) {
      for (int kind = 0; kind < 2; ++kind) {
        for (int64_t iteration : {0, 4}) {
          for (int64_t index = 0; index < 8; ++index) {
            absl::StatusOr<RolloutResult> r =
                (*runner)->EvaluateSample(dist, static_cast<Sampling>(sampling),
                                          static_cast<SampleKind>(kind), iteration, index);
            if (!r.ok()) {
              std::cerr << r.status() << "\n";
              std::exit(1);
            }
            results.push_back({{"sampling", sampling},
                               {"kind", kind},
                               {"iteration", iteration},
                               {"index", index},
                               {"ret", Hex(r->ret)},
                               {"steps", r->steps}});
          }
        }
      }
    }
    out.push_back({{"horizon", c.horizon},
                   {"discount", c.discount},
                   {"seed", c.seed},
                   {"kind", c.kind},
                   {"hidden", c.hidden},
                   {"noise", c.noise},
                   {"initial_std", c.initial_std},
                   {"eta", HexVector(dist.eta)},
                   {"tau", HexVector(dist.tau)},
                   {"results", results}});
  }
  return out;
}

json Fingerprint() {
  absl::StatusOr<std::vector<RolloutResult>> results = FingerprintProbeResults("lq");
  if (!results.ok()) {
    std::cerr << results.status() << "\n";
    std::exit(1);
  }
  json probes = json::array();
  for (const RolloutResult& r : *results)
    probes.push_back({{"ret", Hex(r.ret)}, {"steps", r.steps}});
  return {{"env", "lq"}, {"probes", probes}, {"fingerprint", FingerprintOf(*results)}};
}

}  // namespace
}  // namespace rpgpe

int main() {
  nlohmann::json out;
  out["streams"] = rpgpe::Streams();
  out["noise"] = rpgpe::Noise();
  out["policies"] = rpgpe::Policies();
  out["lq"] = rpgpe::LqRollouts();
  out["fingerprint"] = rpgpe::Fingerprint();
  std::cout << out.dump() << "\n";
  return 0;
}
