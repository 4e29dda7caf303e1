// rpgpe._core: the numerical core of common/ as a Python extension (pybind11).
//
// One source of truth for the numbers a Python worker computes: the random
// streams (common/random.h), theta regeneration (common/search_distribution.h),
// the policies (common/policy.h), the fingerprint's hash
// (common/environment_fingerprint.h) and the rollout loop around a Python
// environment's reset/step (RunEpisode below, the loop of RolloutRunner::Run),
// compiled from the same sources with the same floating-point flags as the C++
// workers (they link the same rpgpe_common library: -O2, SSE2 without FMA,
// -ffp-contract=off for the random streams; python/core/CMakeLists.txt). The
// in-process trainer (rpgpe.train) is in trainer_binding.cc.
//
// Importing the module starts no thread: the rollout pool forks its processes
// from a parent that has imported it (python/rpgpe/_pool.py).
#include "python/core/core_module.h"

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>
#include <time.h>

#include <Eigen/Core>
#include <cmath>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "common/action_space.h"
#include "common/environment.h"
#include "common/environment_fingerprint.h"
#include "common/observation_norm.h"
#include "common/policy.h"
#include "common/random.h"
#include "common/rollout.h"
#include "common/search_distribution.h"
#include "proto/convert.h"
#include "python/core/fork_guard.h"
#include "rpgpe/v1/rpgpe.pb.h"

namespace py = pybind11;

namespace rpgpe::python {
namespace {

using DoubleArray = py::array_t<double, py::array::c_style | py::array::forcecast>;

Eigen::VectorXd ToVector(const DoubleArray& array, const char* field) {
  if (array.ndim() != 1) {
    throw py::value_error(std::string(field) + ": must be a 1-D array, got " +
                          std::to_string(array.ndim()) + " dimensions");
  }
  return Eigen::Map<const Eigen::VectorXd>(array.data(), array.shape(0));
}

// time.monotonic() (CLOCK_MONOTONIC), in seconds: deadlines come from Python.
double MonotonicSeconds() {
  timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  return static_cast<double>(now.tv_sec) + 1e-9 * static_cast<double>(now.tv_nsec);
}

// A policy built by MakePolicy for a Python environment's descriptor, with
// the descriptor's action map (common/action_space.h). Built from the
// serialized protos (rpgpe.v1.EnvironmentDescriptor, rpgpe.v1.PolicySpec)
// through proto/'s conversions, so a Python worker reads a descriptor and a
// policy exactly as the coordinator and the C++ workers do.
class PyPolicy {
 public:
  PyPolicy(const py::bytes& descriptor, const py::bytes& policy_spec) {
    v1::EnvironmentDescriptor descriptor_proto;
    v1::PolicySpec policy_proto;
    if (!descriptor_proto.ParseFromString(std::string(descriptor))) {
      throw py::value_error("descriptor: not a serialized rpgpe.v1.EnvironmentDescriptor");
    }
    if (!policy_proto.ParseFromString(std::string(policy_spec))) {
      throw py::value_error("policy: not a serialized rpgpe.v1.PolicySpec");
    }
    EnvironmentInfo info = EnvironmentInfoFromProto(descriptor_proto);
    if (info.defaults.features.empty()) info.defaults.features = "identity";
    if (absl::Status s = ValidateEnvironmentInfo(info); !s.ok()) {
      throw py::value_error(std::string(s.message()));
    }
    absl::StatusOr<std::unique_ptr<Policy>> policy =
        MakePolicy(PolicySpecFromProto(policy_proto), info);
    if (!policy.ok()) throw py::value_error(std::string(policy.status().message()));
    policy_ = *std::move(policy);
    actions_.emplace(info);
    state_.resize(info.state_dim);
    output_.resize(policy_->action_dim());
  }

  int num_params() const { return policy_->num_params(); }
  int state_dim() const { return policy_->state_dim(); }
  // The policy's outputs (n for a Discrete(n) space).
  int action_dim() const { return policy_->action_dim(); }
  bool discrete() const { return actions_->discrete(); }
  const Policy& policy() const { return *policy_; }
  const ActionMap& actions() const { return *actions_; }

  // The policy's raw output for one state (what the action map maps).
  py::array_t<double> Act(const DoubleArray& theta, const DoubleArray& state) {
    if (theta.size() != num_params()) {
      throw py::value_error("theta: length must be " + std::to_string(num_params()) + ", got " +
                            std::to_string(theta.size()));
    }
    if (state.size() != state_dim()) {
      throw py::value_error("state: length must be " + std::to_string(state_dim()) + ", got " +
                            std::to_string(state.size()));
    }
    Eigen::VectorXd theta_vector = Eigen::Map<const Eigen::VectorXd>(theta.data(), theta.size());
    state_ = Eigen::Map<const Eigen::VectorXd>(state.data(), state.size());
    policy_->Act(theta_vector, state_, &output_);
    py::array_t<double> out(output_.size());
    std::copy(output_.data(), output_.data() + output_.size(), out.mutable_data());
    return out;
  }

 private:
  std::unique_ptr<Policy> policy_;
  std::optional<ActionMap> actions_;
  Eigen::VectorXd state_, output_;
};

// How an episode ended early (python/rpgpe/_environment.py turns these into
// RolloutError messages).
enum class EpisodeFailure {
  kNone = 0,
  kNonFiniteInitialState = 1,
  kNonFiniteReward = 2,
  kNonFiniteState = 3,
  kPastDeadline = 4,
  kWrongStateSize = 5,
  kObservationOverflow = 6,  // a counted state's sums overflow (ObservationOverflowMessage)
};

bool AllFinite(const double* values, py::ssize_t n) {
  for (py::ssize_t i = 0; i < n; ++i) {
    if (!std::isfinite(values[i])) return false;
  }
  return true;
}

// One episode of the deterministic policy theta on a Gymnasium-API instance:
// the loop of RolloutRunner::Run (common/rollout.cc), with env.reset(seed=,
// options={"rpgpe_stream": rng}) and env.step(action) in Python; the action
// is the policy's output through the descriptor's ActionMap: a float64 array
// of action_dim (clipped to the declared bounds), or for a discrete space
// the index (a Python int). Returns
// (return, steps, failure, step of the failure, observation size seen,
// counted states); the return is sum_t weight_t r_t with weight_1 = 1 and
// weight_{t+1} = weight_t * discount, in that order of operations.
// `deadline` is a time.monotonic() value (< 0: none), read after reset and
// after each step. With `normalizer` (None: none) the policy sees each state
// through it; with `count_states` the last element is the states the policy
// acted on as (count, sum, sum of squares) (ObservationSums::Add, in step
// order), else None: both exactly as RolloutRunner::Run.
py::tuple RunEpisode(PyPolicy& policy, py::object env, const DoubleArray& theta, py::object rng,
                     uint64_t reset_seed, int horizon, double discount, double deadline,
                     const ObservationNormalizer* normalizer, bool count_states) {
  const Policy& pi = policy.policy();
  if (theta.ndim() != 1 || theta.shape(0) != pi.num_params()) {
    throw py::value_error("theta: length must be " + std::to_string(pi.num_params()) + ", got " +
                          std::to_string(theta.size()));
  }
  const Eigen::VectorXd theta_vector =
      Eigen::Map<const Eigen::VectorXd>(theta.data(), theta.size());
  const ActionMap& actions = policy.actions();
  Eigen::VectorXd state(pi.state_dim());
  Eigen::VectorXd output(pi.action_dim());
  Eigen::VectorXd action(actions.action_dim());
  if (normalizer != nullptr && normalizer->dim() != pi.state_dim()) {
    throw py::value_error("normalizer: has " + std::to_string(normalizer->dim()) +
                          " dimensions, the environment's state " + std::to_string(pi.state_dim()));
  }
  ObservationSums sums;
  Eigen::VectorXd normalized(pi.state_dim());
  auto done = [&](double ret, int steps, EpisodeFailure failure, int at, py::ssize_t seen) {
    py::object counted = py::none();
    if (count_states && failure == EpisodeFailure::kNone) {
      py::array_t<double> sum(sums.dim()), sum_squares(sums.dim());
      std::copy(sums.sum.data(), sums.sum.data() + sums.dim(), sum.mutable_data());
      std::copy(sums.sum_squares.data(), sums.sum_squares.data() + sums.dim(),
                sum_squares.mutable_data());
      counted = py::make_tuple(sums.count, sum, sum_squares);
    }
    return py::make_tuple(ret, steps, static_cast<int>(failure), at, seen, counted);
  };
  auto read_state = [&](const py::object& obs) -> std::optional<EpisodeFailure> {
    DoubleArray array = DoubleArray::ensure(obs);
    if (!array) throw py::error_already_set();
    if (array.size() != pi.state_dim()) return EpisodeFailure::kWrongStateSize;
    if (!AllFinite(array.data(), array.size())) return EpisodeFailure::kNonFiniteState;
    std::copy(array.data(), array.data() + array.size(), state.data());
    return std::nullopt;
  };
  auto size_of = [](const py::object& obs) -> py::ssize_t {
    DoubleArray array = DoubleArray::ensure(obs);
    return array ? array.size() : -1;
  };

  py::dict options;
  options["rpgpe_stream"] = rng;
  py::object reset = env.attr("reset");
  py::object step = env.attr("step");
  py::tuple first = reset(py::arg("seed") = reset_seed, py::arg("options") = options);
  if (deadline >= 0 && MonotonicSeconds() > deadline) {
    return done(0.0, 0, EpisodeFailure::kPastDeadline, 0, 0);
  }
  py::object obs = first[0];
  if (std::optional<EpisodeFailure> bad = read_state(obs)) {
    return done(
        0.0, 0,
        *bad == EpisodeFailure::kNonFiniteState ? EpisodeFailure::kNonFiniteInitialState : *bad, 0,
        size_of(obs));
  }
  double ret = 0.0;
  double weight = 1.0;
  int steps = 0;
  for (int t = 1; t <= horizon; ++t) {
    if (count_states) {
      if (!sums.Add(state)) {
        return done(ret, steps, EpisodeFailure::kObservationOverflow, t - 1, 0);
      }
    }
    if (normalizer != nullptr) {
      normalizer->Apply(state, &normalized);
      pi.Act(theta_vector, normalized, &output);
    } else {
      pi.Act(theta_vector, state, &output);
    }
    py::tuple outcome;
    if (actions.discrete()) {
      // Discrete(n): the index itself, as Gymnasium's step takes it.
      outcome = step(py::int_(ActionMap::ArgMax(output)));
    } else {
      actions.Apply(output, &action);
      py::array_t<double> action_array(action.size());
      std::copy(action.data(), action.data() + action.size(), action_array.mutable_data());
      outcome = step(action_array);
    }
    if (deadline >= 0 && MonotonicSeconds() > deadline) {
      return done(ret, steps, EpisodeFailure::kPastDeadline, t, 0);
    }
    if (outcome.size() != 5) {
      throw py::value_error(
          "step() must return (observation, reward, terminated, truncated, "
          "info), got a tuple of " +
          std::to_string(outcome.size()));
    }
    const double reward = py::cast<double>(py::float_(outcome[1]));
    if (!std::isfinite(reward)) return done(ret, steps, EpisodeFailure::kNonFiniteReward, t, 0);
    py::object next = outcome[0];
    if (std::optional<EpisodeFailure> bad = read_state(next)) {
      return done(ret, steps, *bad, t, size_of(next));
    }
    ret = ret + weight * reward;
    steps = t;
    if (py::bool_(outcome[2]) || py::bool_(outcome[3])) break;
    weight = weight * discount;
  }
  return done(ret, steps, EpisodeFailure::kNone, steps, 0);
}

// thetas[k] = eta + tau .* z for sample lo + k of (seed, iteration, stream):
// SampleTheta, (hi - lo) x d, row-major.
py::array_t<double> SampleThetasRange(const DoubleArray& eta, const DoubleArray& tau, uint64_t seed,
                                      int64_t iteration, int64_t lo, int64_t hi, int sampling,
                                      int stream) {
  SearchDistribution dist{ToVector(eta, "eta"), ToVector(tau, "tau")};
  if (dist.tau.size() != dist.eta.size()) {
    throw py::value_error("tau: length must be that of eta (" + std::to_string(dist.eta.size()) +
                          "), got " + std::to_string(dist.tau.size()));
  }
  if (lo < 0 || hi < lo) {
    throw py::value_error("samples: need 0 <= lo <= hi, got [" + std::to_string(lo) + ", " +
                          std::to_string(hi) + ")");
  }
  if (sampling != 0 && sampling != 1) throw py::value_error("sampling: must be 0 (iid) or 1");
  if (stream < 0 || stream > 5) throw py::value_error("stream: must be a StreamId (0 to 5)");
  const int64_t d = dist.dim();
  py::array_t<double> out({hi - lo, d});
  double* data = out.mutable_data();
  {
    py::gil_scoped_release unlocked;
    for (int64_t i = lo; i < hi; ++i) {
      Eigen::Map<Eigen::VectorXd> row(data + (i - lo) * d, d);
      SampleTheta(dist, seed, iteration, i, static_cast<Sampling>(sampling),
                  static_cast<StreamId>(stream), row);
    }
  }
  return out;
}

std::string FingerprintOfResults(const std::vector<std::pair<double, int32_t>>& results) {
  std::vector<RolloutResult> converted;
  converted.reserve(results.size());
  for (const auto& [ret, steps] : results) converted.push_back(RolloutResult{ret, steps, {}});
  return FingerprintOf(converted);
}

}  // namespace
}  // namespace rpgpe::python

PYBIND11_MODULE(_core, m) {
  using namespace rpgpe;
  using namespace rpgpe::python;
  m.doc() =
      "rpgpe's numerical core (common/) for the Python SDK: random streams, theta "
      "regeneration, policies, the rollout loop and the in-process trainer";

  // In sanitized builds, before gRPC registers its own fork handlers (python/core/fork_guard.h).
  const bool fork_guard = InstallSanitizerForkGuard();
  m.attr("sanitizer_fork_guard") = fork_guard;

  py::class_<RandomStream>(m, "RandomStream",
                           "The stream of cell (seed, iteration, index, stream), "
                           "common/random.h. Not thread safe (a small value type).")
      .def(py::init([](uint64_t seed, uint64_t iteration, uint64_t index, int stream) {
             return RandomStream(seed, iteration, index, static_cast<StreamId>(stream));
           }),
           py::arg("seed"), py::arg("iteration"), py::arg("index"), py::arg("stream"))
      .def_property_readonly("stream",
                             [](const RandomStream& r) { return static_cast<int>(r.stream()); })
      .def("next_u64", &RandomStream::NextU64)
      .def("uniform", &RandomStream::Uniform, "Uniform on (0, 1): never exactly 0 or 1.")
      .def("normal", &RandomStream::Normal, "Standard normal (Box-Muller, sine half cached).")
      .def("NextU64", &RandomStream::NextU64)
      .def("Uniform", &RandomStream::Uniform)
      .def("Normal", &RandomStream::Normal)
      .def("copy", [](const RandomStream& r) { return RandomStream(r); })
      .def("__copy__", [](const RandomStream& r) { return RandomStream(r); });

  m.def("sample_thetas", &SampleThetasRange, py::arg("eta"), py::arg("tau"), py::arg("seed"),
        py::arg("iteration"), py::arg("lo"), py::arg("hi"), py::arg("sampling"), py::arg("stream"),
        "(hi - lo) x d: row k is theta = eta + tau .* z of sample lo + k (SampleTheta).");

  py::class_<PyPolicy>(m, "Policy", "A deterministic policy a = pi(s; theta) (common/policy.h).")
      .def(py::init<const py::bytes&, const py::bytes&>(), py::arg("descriptor"), py::arg("policy"),
           "From a serialized rpgpe.v1.EnvironmentDescriptor and rpgpe.v1.PolicySpec; "
           "ValueError naming the field (ValidateEnvironmentInfo's or MakePolicy's message).")
      .def_property_readonly("num_params", &PyPolicy::num_params)
      .def_property_readonly("state_dim", &PyPolicy::state_dim)
      .def_property_readonly("action_dim", &PyPolicy::action_dim,
                             "The policy's outputs (n for a Discrete(n) space).")
      .def_property_readonly("discrete", &PyPolicy::discrete)
      .def("act", &PyPolicy::Act, py::arg("theta"), py::arg("state"),
           "The policy's output (a new float64 array of action_dim) for one state, before "
           "the action map.");

  py::class_<ObservationNormalizer>(m, "ObservationNormalizer",
                                    "An iteration's frozen observation normalizer "
                                    "(common/observation_norm.h): input = clip((s - mean) / std, "
                                    "-10, 10).")
      .def(py::init([](const DoubleArray& mean, const DoubleArray& std) {
             absl::StatusOr<ObservationNormalizer> n = ObservationNormalizer::FromMoments(
                 ToVector(mean, "obs_mean"), ToVector(std, "obs_std"));
             if (!n.ok()) throw py::value_error(std::string(n.status().message()));
             return *std::move(n);
           }),
           py::arg("mean"), py::arg("std"))
      .def_property_readonly("mean",
                             [](const ObservationNormalizer& n) {
                               return py::array_t<double>(n.dim(), n.mean().data());
                             })
      .def_property_readonly("std", [](const ObservationNormalizer& n) {
        return py::array_t<double>(n.dim(), n.std().data());
      });

  m.def("run_episode", &RunEpisode, py::arg("policy"), py::arg("env"), py::arg("theta"),
        py::arg("rng"), py::arg("reset_seed"), py::arg("horizon"), py::arg("discount"),
        py::arg("deadline"), py::arg("normalizer") = nullptr, py::arg("count_states") = false,
        "(return, steps, failure, failure step, observation size, counted states or None) of "
        "one episode: the loop of RolloutRunner::Run around env.reset/env.step.");

  m.def("fingerprint_of", &FingerprintOfResults, py::arg("results"),
        "\"p1:\" + FNV-1a 64 of (return, steps) probe results (FingerprintOf).");

  DefineTrainer(m);
  DefinePolicyFile(m);
}
