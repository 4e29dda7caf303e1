#include "client/job_flags.h"

#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <limits>
#include <sstream>
#include <system_error>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/environment.h"
#include "common/job_spec.h"
#include "common/policy.h"
#include "common/text.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

absl::Status FlagError(absl::string_view flag, absl::string_view what, absl::string_view text) {
  return absl::InvalidArgumentError(absl::StrCat(flag, ": ", what, ", got '", text, "'"));
}

template <typename Int>
absl::StatusOr<Int> ParseInteger(absl::string_view flag, absl::string_view text) {
  const absl::string_view s = absl::StripAsciiWhitespace(text);
  Int value = 0;
  const char* const end = s.data() + s.size();
  const auto [ptr, ec] = std::from_chars(s.data(), end, value);
  if (s.empty() || ptr != end || ec == std::errc::invalid_argument) {
    return FlagError(flag, "must be an integer", text);
  }
  if (ec == std::errc::result_out_of_range) {
    return FlagError(flag,
                     absl::StrCat("must be an integer in [", std::numeric_limits<Int>::min(), ", ",
                                  std::numeric_limits<Int>::max(), "]"),
                     text);
  }
  return value;
}

// A job spec is a few KB, or d numbers of an initial eta.
absl::StatusOr<std::string> ReadSpecFile(const std::string& path) {
  return ReadFlagFile("--spec", path, kMaxSpecFileBytes);
}

}  // namespace

absl::StatusOr<std::string> ReadFlagFile(absl::string_view flag, const std::string& path,
                                         size_t max_bytes) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::InvalidArgumentError(absl::StrCat(flag, ": cannot open '", path, "'"));
  }
  std::string contents;
  char buffer[1 << 16];
  while (in.read(buffer, sizeof(buffer)) || in.gcount() > 0) {
    contents.append(buffer, static_cast<size_t>(in.gcount()));
    if (contents.size() > max_bytes) {
      return absl::InvalidArgumentError(
          absl::StrCat(flag, ": '", path, "' is larger than ", max_bytes >> 20, " MiB"));
    }
  }
  if (in.bad()) {
    return absl::InvalidArgumentError(absl::StrCat(flag, ": cannot read '", path, "'"));
  }
  return contents;
}

absl::StatusOr<double> ParseFiniteDouble(absl::string_view flag, absl::string_view text) {
  const std::string s(absl::StripAsciiWhitespace(text));
  if (s.empty()) return FlagError(flag, "must be a finite number", text);
  // strtod: C locale (the CLI never calls setlocale), accepts decimal and
  // hexadecimal floating point; overflow gives +-inf (rejected below),
  // underflow a subnormal or zero (accepted).
  errno = 0;
  char* end = nullptr;
  const double value = std::strtod(s.c_str(), &end);
  if (end != s.c_str() + s.size() || !std::isfinite(value)) {
    return FlagError(flag, "must be a finite number", text);
  }
  return value;
}

absl::StatusOr<int32_t> ParseInt32(absl::string_view flag, absl::string_view text) {
  return ParseInteger<int32_t>(flag, text);
}

absl::StatusOr<int64_t> ParseInt64(absl::string_view flag, absl::string_view text) {
  return ParseInteger<int64_t>(flag, text);
}

absl::StatusOr<uint64_t> ParseUint64(absl::string_view flag, absl::string_view text) {
  // from_chars<unsigned> rejects a leading '-', so "-1" is "must be an integer".
  if (absl::StartsWith(absl::StripAsciiWhitespace(text), "-")) {
    return FlagError(
        flag, absl::StrCat("must be an integer in [0, ", std::numeric_limits<uint64_t>::max(), "]"),
        text);
  }
  return ParseInteger<uint64_t>(flag, text);
}

absl::StatusOr<bool> ParseBool(absl::string_view flag, absl::string_view text) {
  const std::string s = absl::AsciiStrToLower(absl::StripAsciiWhitespace(text));
  if (s == "true" || s == "1" || s == "yes" || s == "on") return true;
  if (s == "false" || s == "0" || s == "no" || s == "off") return false;
  return FlagError(flag, "must be true or false", text);
}

namespace {

// A non-empty comma-separated list, entry i parsed by parse("<flag>[i]", entry);
// `what` names the list's kind in the error for an empty text.
template <typename T>
absl::StatusOr<std::vector<T>> ParseList(absl::string_view flag, absl::string_view text,
                                         absl::string_view what,
                                         absl::StatusOr<T> (*parse)(absl::string_view flag,
                                                                    absl::string_view text)) {
  if (absl::StripAsciiWhitespace(text).empty()) {
    return FlagError(flag, absl::StrCat("must be a comma-separated list of ", what), text);
  }
  std::vector<T> values;
  int index = 0;
  for (absl::string_view entry : absl::StrSplit(text, ',')) {
    absl::StatusOr<T> value = parse(absl::StrCat(flag, "[", index, "]"), entry);
    if (!value.ok()) return value.status();
    values.push_back(*value);
    ++index;
  }
  return values;
}

}  // namespace

absl::StatusOr<std::vector<double>> ParseDoubleList(absl::string_view flag,
                                                    absl::string_view text) {
  return ParseList<double>(flag, text, "finite numbers", &ParseFiniteDouble);
}

absl::StatusOr<std::vector<int32_t>> ParseInt32List(absl::string_view flag,
                                                    absl::string_view text) {
  return ParseList<int32_t>(flag, text, "integers", &ParseInt32);
}

JobFlags::JobFlags(CLI::App* app, JobFlagSet set) : flag_set_(set) {
  const bool job = set == JobFlagSet::kJob;
  if (job) {
    Add(app, "--spec", "FILE",
        "JobSpec JSON file (protobuf JSON mapping); flags given explicitly override it");
    Add(app, "--name", "NAME", "free-form job label");
  }
  Add(app, "--env", "NAME",
      absl::StrCat(
          "environment (built in: ", absl::StrJoin(EnvironmentRegistry::Global().Names(), ", "),
          "); `rpgpe envs` lists what the coordinator's workers offer, `rpgpe envs "
          "--local` this build's"));
  Add(app, "--env-version", "VERSION",
      "run this version of the environment (default: the one the workers offer)");
  Add(app, "--env-fingerprint", "FINGERPRINT",
      "run only the build of the environment with this fingerprint (as `rpgpe envs` shows "
      "it; default: the build the coordinator's rule chooses, docs/reliability.md section 3)");
  if (job) {
    app->add_flag("--wait-for-env", wait_for_env_,
                  "accept the job although no live worker offers its environment yet; it waits "
                  "for one");
  }
  {
    Flag& f = flags_["--env-param"];
    f.option = app->add_option("--env-param", f.values,
                               "environment parameter (repeatable), e.g. noise=0.1; `rpgpe "
                               "envs NAME` (or `rpgpe envs --local NAME`) lists the "
                               "environment's parameters, defaults and ranges")
                   ->type_name("KEY=VALUE")
                   ->expected(1)
                   ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
  }
  Add(app, "--max-force", "F", "shorthand for --env-param max_force=F");
  if (job) {
    Add(app, "--method", "NAME",
        "pgpe, pgpe-ob, r-pgpe, r-pgpe-ob (default), sys-pgpe (needs --sampling symmetric)");
    Add(app, "--samples", "N", "samples per iteration (default 10)");
  }
  Add(app, "--horizon", "T", "episode length (default: the environment's)");
  Add(app, "--discount", "G", "discount gamma in (0, 1] (default: the environment's)");
  if (job) Add(app, "--iterations", "K", "number of updates (default 50)");
  Add(app, "--seed", "S", "random seed (default 1)");
  if (job) {
    Add(app, "--lambda0", "L", "initial regularization weight (default 1e-6)");
    Add(app, "--lambda-schedule", "KIND", "adaptive (default) or fixed");
    Add(app, "--lambda-min", "L", "adaptive lambda lower bound (default 1e-8)");
    Add(app, "--lambda-max", "L", "adaptive lambda upper bound (default 1e-2)");
    Add(app, "--lambda-factor", "F", "adaptive lambda factor > 1 (default 10)");
    Add(app, "--variance-gradient", "FORM", "paper (default) or exact");
    Add(app, "--sampling", "KIND", "iid (default) or symmetric");
    Add(app, "--fitness-shaping", "KIND",
        "none (default) or centered-ranks (what the estimator sees instead of the returns)");
    Add(app, "--obs-norm", "none|running",
        "running: the policy sees each state as (s - mean) / std, with the statistics of the "
        "earlier iterations' training rollouts (default none; docs/observation-normalization.md)");
    Add(app, "--preset", "NAME",
        "paper (default: the paper's R-PGPE_OB) or field (sys-pgpe on symmetric samples, "
        "centered ranks, clipup 0.5/max speed 1/momentum 0.9, tau rate 0.1 and max change 0.2, "
        "eta_init zero, N=50, 300 iterations); explicit flags override it (docs/cli.md)");
    Add(app, "--step", "KIND", "normalized (default), constant, adam or clipup");
    Add(app, "--alpha", "A", "normalized step length (default 1)");
    Add(app, "--learning-rate", "R", "constant/adam learning rate, clipup step size (default 0.1)");
    Add(app, "--momentum", "M", "clipup momentum in [0, 1) (default 0.9)");
    Add(app, "--max-speed", "V", "clipup maximum speed > 0 (default 2 x --learning-rate)");
    Add(app, "--tau-learning-rate", "R", "clipup: tau's learning rate >= 0 (default 0.1)");
    Add(app, "--tau-max-change", "F",
        "clipup: largest relative change of each tau_i per step, in (0, 1) (default 0.2)");
    Add(app, "--tau-floor", "T", "lower bound of every tau_i (default 0.01)");
    Add(app, "--test-episodes", "E", "episodes of the final test return (default 100)");
    Add(app, "--test-interval", "K", "also test every K iterations (default 0: only at the end)");
    Add(app, "--rollout-budget-ms", "MS",
        "wall time one rollout may take on a worker, in [1, 604800000] ms (default 10000 + 100 "
        "x horizon); a rollout past it fails the job with a message naming the sample");
    Add(app, "--record-vectors", "all|none|every:K",
        absl::StrCat("which iterations keep their d-sized vectors (eta, tau before and after, "
                     "direction) in the history; every:K keeps 0, K, 2K, ... and the last "
                     "(default: all when d <= ",
                     kRecordVectorsAutoMaxDimension, ", none above)"));
    Add(app, "--eta-init", "KIND", "normal (default, N(0, I) from the seed) or zero");
    Add(app, "--initial-eta", "V1,V2,...", "initial eta (d entries)");
    Add(app, "--initial-tau", "X|V1,V2,...", "initial tau: every tau_i, or d entries");
  }
  Add(app, "--features", "KIND",
      "identity, rbf, or auto (rbf over a small grid, else identity; --preset field's) "
      "(default: the environment's)");
  Add(app, "--rbf-grid", "K",
      absl::StrCat("rbf: K centres per state dimension over the environment's observation "
                   "bounds, or over +-3 std with --obs-norm running (widths: the spacing x "
                   "--rbf-width), in [1, ",
                   kMaxRbfGridPerDimension, "] and at most ", kMaxRbfGridKernels,
                   " kernels (default: the environment's grid, else ", kDefaultRbfGrid, ")"));
  Add(app, "--rbf-centers", "C1,C2,...;C1,...",
      "rbf: the centres, one comma-separated list per state dimension, the lists separated by "
      "';' (the kernels are their Cartesian product)");
  Add(app, "--rbf-width", "W",
      "rbf: the kernels' width > 0 (default 1; for a grid from the bounds, the factor of its "
      "spacing)");
  Add(app, "--rbf-widths", "W1,W2,...", "rbf: one width > 0 per state dimension");
  Add(app, "--bias", "BOOL", "append a constant feature: true or false");
  Add(app, "--policy", "KIND", "linear (default) or mlp");
  Add(app, "--hidden", "N1,N2,...", "mlp hidden layer widths, e.g. 64,64");
  Add(app, "--output-tanh-scale", "X",
      "mlp output a = X tanh(z) for X > 0 (default 0: linear output)");
}

void JobFlags::Add(CLI::App* app, const std::string& name, const std::string& type_name,
                   const std::string& help) {
  Flag& f = flags_[name];
  // Given twice, the last value wins (so scripts can append overrides).
  f.option = app->add_option(name, f.value, help)
                 ->type_name(type_name)
                 ->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
}

bool JobFlags::Given(absl::string_view flag) const {
  const auto it = flags_.find(std::string(flag));
  return it != flags_.end() && it->second.option->count() > 0;
}

std::vector<std::string> JobFlags::GivenFlags() const {
  std::vector<std::string> given;
  for (const auto& [name, flag] : flags_) {
    if (flag.option->count() > 0) given.push_back(name);
  }
  return given;
}

std::optional<std::string> JobFlags::Value(absl::string_view flag) const {
  if (!Given(flag)) return std::nullopt;
  return flags_.find(std::string(flag))->second.value;
}

template <typename T, typename Message, typename Setter>
absl::Status JobFlags::ApplyParsed(absl::string_view flag, FlagParser<T> parse, Message* message,
                                   Setter setter) const {
  if (std::optional<std::string> v = Value(flag)) {
    absl::StatusOr<T> x = parse(flag, *v);
    if (!x.ok()) return x.status();
    (message->*setter)(*x);
  }
  return absl::OkStatus();
}

absl::StatusOr<v1::JobSpec> JobFlags::ToProto() const {
  v1::JobSpec proto;
  if (std::optional<std::string> path = Value("--spec")) {
    absl::StatusOr<std::string> json = ReadSpecFile(*path);
    if (!json.ok()) return json.status();
    absl::StatusOr<v1::JobSpec> from_file = JobSpecProtoFromJson(*json);
    if (!from_file.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("--spec '", *path, "': ", from_file.status().message()));
    }
    proto = *std::move(from_file);
  }
  if (std::optional<std::string> v = Value("--name")) proto.set_name(*v);
  if (absl::Status s = ApplyEnvFlags(&proto); !s.ok()) return s;
  if (absl::Status s = ApplyPolicyFlags(proto.mutable_policy()); !s.ok()) return s;
  if (absl::Status s = ApplyProblemScalarFlags(&proto); !s.ok()) return s;
  if (flag_set_ == JobFlagSet::kProblem) return proto;
  if (absl::Status s = ApplyTrainingFlags(&proto); !s.ok()) return s;
  if (absl::Status s = ApplyStepRuleFlags(proto.mutable_lambda(), proto.mutable_step()); !s.ok()) {
    return s;
  }
  if (absl::Status s = ApplyInitialDistributionFlags(&proto); !s.ok()) return s;
  return proto;
}

absl::StatusOr<JobSpec> JobFlags::Resolve() const {
  absl::StatusOr<v1::JobSpec> proto = ToProto();
  if (!proto.ok()) return proto.status();
  return ResolveJobSpec(JobRequestFromProto(*proto));
}

absl::Status JobFlags::ApplyEnvFlags(v1::JobSpec* proto) const {
  v1::EnvSpec* env = proto->mutable_env();
  if (std::optional<std::string> name = Value("--env")) {
    if (*name != env->name()) env->clear_params();
    env->set_name(*name);
  }
  if (Given("--env-param")) {
    for (const std::string& entry : flags_.find("--env-param")->second.values) {
      const size_t eq = entry.find('=');
      const std::string key(absl::StripAsciiWhitespace(absl::string_view(entry).substr(0, eq)));
      if (eq == std::string::npos || key.empty()) {
        return FlagError("--env-param", "must be KEY=VALUE", entry);
      }
      absl::StatusOr<double> value =
          ParseFiniteDouble(absl::StrCat("--env-param ", key), entry.substr(eq + 1));
      if (!value.ok()) return value.status();
      (*env->mutable_params())[key] = *value;
    }
  }
  if (std::optional<std::string> v = Value("--env-version")) proto->set_env_version(*v);
  if (std::optional<std::string> v = Value("--env-fingerprint")) proto->set_env_fingerprint(*v);
  if (wait_for_env_) proto->set_wait_for_env(true);
  if (std::optional<std::string> v = Value("--max-force")) {
    absl::StatusOr<double> value = ParseFiniteDouble("--max-force", *v);
    if (!value.ok()) return value.status();
    (*env->mutable_params())["max_force"] = *value;
  }
  return absl::OkStatus();
}

absl::Status JobFlags::ApplyPolicyFlags(v1::PolicySpec* policy) const {
  if (std::optional<std::string> v = Value("--features")) policy->set_features(*v);
  if (std::optional<std::string> v = Value("--bias")) {
    absl::StatusOr<bool> bias = ParseBool("--bias", *v);
    if (!bias.ok()) return bias.status();
    policy->set_bias(*bias);
  }
  if (std::optional<std::string> v = Value("--policy")) {
    policy->set_kind(*v);
    if (*v == "linear") {
      policy->clear_hidden();
      policy->clear_output_tanh_scale();
    }
  }
  if (Given("--rbf-grid")) {
    // A grid of K replaces the centres and widths a spec file wrote out (a
    // bound job's spec, say); --rbf-widths below may give widths again.
    policy->clear_rbf_centers();
    policy->clear_rbf_widths();
  }
  if (absl::Status s =
          ApplyParsed("--rbf-grid", &ParseInt32, policy, &v1::PolicySpec::set_rbf_grid);
      !s.ok()) {
    return s;
  }
  if (std::optional<std::string> v = Value("--rbf-centers")) {
    policy->clear_rbf_centers();
    int dimension = 0;
    for (absl::string_view grid : absl::StrSplit(*v, ';')) {
      absl::StatusOr<std::vector<double>> centres =
          ParseDoubleList(absl::StrCat("--rbf-centers[", dimension, "]"), grid);
      if (!centres.ok()) return centres.status();
      policy->add_rbf_centers()->mutable_values()->Add(centres->begin(), centres->end());
      ++dimension;
    }
  }
  if (absl::Status s =
          ApplyParsed("--rbf-width", &ParseFiniteDouble, policy, &v1::PolicySpec::set_rbf_width);
      !s.ok()) {
    return s;
  }
  if (std::optional<std::string> v = Value("--rbf-widths")) {
    absl::StatusOr<std::vector<double>> widths = ParseDoubleList("--rbf-widths", *v);
    if (!widths.ok()) return widths.status();
    policy->clear_rbf_widths();
    policy->mutable_rbf_widths()->Add(widths->begin(), widths->end());
  }
  if (std::optional<std::string> v = Value("--hidden")) {
    absl::StatusOr<std::vector<int32_t>> hidden = ParseInt32List("--hidden", *v);
    if (!hidden.ok()) return hidden.status();
    policy->clear_hidden();
    for (int32_t width : *hidden) policy->add_hidden(width);
  }
  return ApplyParsed("--output-tanh-scale", &ParseFiniteDouble, policy,
                     &v1::PolicySpec::set_output_tanh_scale);
}

absl::Status JobFlags::ApplyProblemScalarFlags(v1::JobSpec* proto) const {
  if (absl::Status s = ApplyParsed("--horizon", &ParseInt32, proto, &v1::JobSpec::set_horizon);
      !s.ok()) {
    return s;
  }
  if (absl::Status s =
          ApplyParsed("--discount", &ParseFiniteDouble, proto, &v1::JobSpec::set_discount);
      !s.ok()) {
    return s;
  }
  return ApplyParsed("--seed", &ParseUint64, proto, &v1::JobSpec::set_seed);
}

absl::Status JobFlags::ApplyTrainingFlags(v1::JobSpec* proto) const {
  if (std::optional<std::string> v = Value("--method")) proto->set_method(*v);
  if (std::optional<std::string> v = Value("--variance-gradient")) {
    proto->set_variance_gradient(*v);
  }
  if (std::optional<std::string> v = Value("--sampling")) proto->set_sampling(*v);
  if (std::optional<std::string> v = Value("--fitness-shaping")) proto->set_fitness_shaping(*v);
  if (std::optional<std::string> v = Value("--preset")) proto->set_preset(*v);
  if (std::optional<std::string> v = Value("--obs-norm")) proto->set_obs_norm(*v);
  for (const auto& [flag, setter] :
       {std::pair{"--samples", &v1::JobSpec::set_samples},
        std::pair{"--iterations", &v1::JobSpec::set_iterations},
        std::pair{"--test-episodes", &v1::JobSpec::set_test_episodes},
        std::pair{"--test-interval", &v1::JobSpec::set_test_interval}}) {
    if (absl::Status s = ApplyParsed(flag, &ParseInt32, proto, setter); !s.ok()) return s;
  }
  if (absl::Status s = ApplyParsed("--rollout-budget-ms", &ParseInt64, proto,
                                   &v1::JobSpec::set_rollout_budget_ms);
      !s.ok()) {
    return s;
  }
  if (std::optional<std::string> v = Value("--record-vectors")) {
    if (absl::StatusOr<RecordVectors> policy = ParseRecordVectors(*v); !policy.ok() || v->empty()) {
      return absl::InvalidArgumentError(absl::StrCat(
          "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got ",
          QuoteForMessage(*v)));
    }
    proto->set_record_vectors(*v);
  }
  return absl::OkStatus();
}

absl::Status JobFlags::ApplyStepRuleFlags(v1::LambdaSchedule* lambda, v1::StepRule* step) const {
  if (std::optional<std::string> v = Value("--lambda-schedule")) lambda->set_kind(*v);
  for (const auto& [flag, setter] :
       {std::pair{"--lambda0", &v1::LambdaSchedule::set_lambda0},
        std::pair{"--lambda-min", &v1::LambdaSchedule::set_min},
        std::pair{"--lambda-max", &v1::LambdaSchedule::set_max},
        std::pair{"--lambda-factor", &v1::LambdaSchedule::set_factor}}) {
    if (absl::Status s = ApplyParsed(flag, &ParseFiniteDouble, lambda, setter); !s.ok()) return s;
  }
  if (std::optional<std::string> v = Value("--step")) step->set_kind(*v);
  for (const auto& [flag, setter] :
       {std::pair{"--alpha", &v1::StepRule::set_alpha},
        std::pair{"--learning-rate", &v1::StepRule::set_learning_rate},
        std::pair{"--tau-floor", &v1::StepRule::set_tau_floor},
        std::pair{"--momentum", &v1::StepRule::set_momentum},
        std::pair{"--max-speed", &v1::StepRule::set_max_speed},
        std::pair{"--tau-learning-rate", &v1::StepRule::set_tau_learning_rate},
        std::pair{"--tau-max-change", &v1::StepRule::set_tau_max_change}}) {
    if (absl::Status s = ApplyParsed(flag, &ParseFiniteDouble, step, setter); !s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::Status JobFlags::ApplyInitialDistributionFlags(v1::JobSpec* proto) const {
  if (std::optional<std::string> v = Value("--eta-init")) {
    proto->set_eta_init(*v);
    proto->clear_initial_eta();
  }
  if (std::optional<std::string> v = Value("--initial-eta")) {
    absl::StatusOr<std::vector<double>> eta = ParseDoubleList("--initial-eta", *v);
    if (!eta.ok()) return eta.status();
    proto->clear_initial_eta();
    for (double x : *eta) proto->add_initial_eta(x);
  }
  if (std::optional<std::string> v = Value("--initial-tau")) {
    proto->clear_initial_tau_vector();
    if (v->find(',') == std::string::npos) {
      absl::StatusOr<double> tau = ParseFiniteDouble("--initial-tau", *v);
      if (!tau.ok()) return tau.status();
      proto->set_initial_tau(*tau);
    } else {
      absl::StatusOr<std::vector<double>> tau = ParseDoubleList("--initial-tau", *v);
      if (!tau.ok()) return tau.status();
      for (double x : *tau) proto->add_initial_tau_vector(x);
    }
  }
  return absl::OkStatus();
}

}  // namespace rpgpe
