// Job flags -> v1::JobSpec: only the flags given are set, a --spec file is
// overridden by explicit flags, and bad numbers are rejected naming the flag.
#include "client/job_flags.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <CLI/CLI.hpp>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "common/observation_norm.h"
#include "common/policy.h"
#include "proto/convert.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;
using ::testing::StartsWith;

// Parses `args` (without the program name) with the flags of `set`.
absl::StatusOr<v1::JobSpec> Parse(const std::vector<std::string>& args,
                                  JobFlagSet set = JobFlagSet::kJob) {
  CLI::App app("test");
  JobFlags flags(&app, set);
  std::vector<const char*> argv = {"test"};
  for (const std::string& a : args) argv.push_back(a.c_str());
  app.parse(static_cast<int>(argv.size()), argv.data());
  return flags.ToProto();
}

std::string WriteTempFile(const std::string& name, const std::string& contents) {
  const std::string path = testing::TempDir() + "/" + name;
  std::ofstream(path) << contents;
  return path;
}

TEST(JobFlagsTest, OnlyGivenFlagsAreSet) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--env", "lq"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->env().name(), "lq");
  EXPECT_TRUE(proto->env().params().empty());
  EXPECT_FALSE(proto->has_samples());
  EXPECT_FALSE(proto->has_horizon());
  EXPECT_FALSE(proto->has_discount());
  EXPECT_FALSE(proto->has_iterations());
  EXPECT_FALSE(proto->has_seed());
  EXPECT_FALSE(proto->has_initial_tau());
  EXPECT_FALSE(proto->has_test_episodes());
  EXPECT_FALSE(proto->has_test_interval());
  EXPECT_TRUE(proto->method().empty());
  EXPECT_TRUE(proto->sampling().empty());
  EXPECT_TRUE(proto->variance_gradient().empty());
  EXPECT_TRUE(proto->eta_init().empty());
  EXPECT_TRUE(proto->name().empty());
  EXPECT_EQ(proto->initial_eta_size(), 0);
  EXPECT_EQ(proto->initial_tau_vector_size(), 0);
  EXPECT_TRUE(proto->policy().features().empty());
  EXPECT_FALSE(proto->policy().has_bias());
  EXPECT_TRUE(proto->step().kind().empty());
  EXPECT_FALSE(proto->step().has_alpha());
  EXPECT_FALSE(proto->step().has_learning_rate());
  EXPECT_FALSE(proto->step().has_tau_floor());
  EXPECT_TRUE(proto->lambda().kind().empty());
  EXPECT_FALSE(proto->lambda().has_lambda0());
  EXPECT_FALSE(proto->lambda().has_min());
  EXPECT_FALSE(proto->lambda().has_max());
  EXPECT_FALSE(proto->lambda().has_factor());

  // Defaults resolve in ResolveJobSpec: lq's T = 10, gamma = 0.99.
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(*proto));
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.horizon, 10);
  EXPECT_DOUBLE_EQ(spec->problem.discount, 0.99);
  EXPECT_EQ(spec->samples, 10);
  EXPECT_EQ(spec->problem.seed, 1u);
}

// The RBF flags (issue 30): a grid over the observation bounds, explicit
// centres per dimension, one width or one per dimension; through
// ResolveJobSpec, the grid and its range checks.
TEST(JobFlagsTest, TheRbfFlagsSetTheGridTheCentresAndTheWidths) {
  absl::StatusOr<v1::JobSpec> proto =
      Parse({"--env", "mountain-car", "--features", "rbf", "--rbf-grid", "4", "--rbf-width", "0.5",
             "--rbf-widths", "0.1,0.01"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().rbf_grid(), 4);
  EXPECT_EQ(proto->policy().rbf_width(), 0.5);
  EXPECT_THAT(proto->policy().rbf_widths(), ::testing::ElementsAre(0.1, 0.01));
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(*proto));
  ASSERT_TRUE(spec.ok()) << spec.status();
  // Bound, the grid is written out (ExplicitPolicySpec): 4 centres per
  // dimension over the bounds, the given widths kept.
  EXPECT_EQ(spec->problem.policy.rbf_grid, 0);
  ASSERT_EQ(spec->problem.policy.rbf_centers.size(), 2u);
  EXPECT_EQ(spec->problem.policy.rbf_centers[0].size(), 4u);
  EXPECT_EQ(spec->problem.policy.rbf_centers[1].size(), 4u);
  EXPECT_THAT(spec->problem.policy.rbf_widths, ::testing::ElementsAre(0.1, 0.01));
  absl::StatusOr<int> d = ParameterDimension(*spec);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(*d, 16 + (spec->environment.defaults.bias ? 1 : 0));

  proto = Parse(
      {"--env", "mountain-car", "--features", "rbf", "--rbf-centers", "-1, 0, 0.5; -0.05,0.05"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  ASSERT_EQ(proto->policy().rbf_centers_size(), 2);
  EXPECT_THAT(proto->policy().rbf_centers(0).values(), ::testing::ElementsAre(-1.0, 0.0, 0.5));
  EXPECT_THAT(proto->policy().rbf_centers(1).values(), ::testing::ElementsAre(-0.05, 0.05));
  spec = ResolveJobSpec(JobRequestFromProto(*proto));
  ASSERT_TRUE(spec.ok()) << spec.status();
  d = ParameterDimension(*spec);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 6 + (spec->environment.defaults.bias ? 1 : 0));

  // Out of range, or both a grid and centres: named by ResolveJobSpec.
  for (const auto& [args, message] : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {{"--rbf-grid", "0"}, "policy.rbf_grid: must be in [1, 4096]"},
           {{"--rbf-grid", "5000"}, "policy.rbf_grid: must be in [1, 4096]"},
           {{"--rbf-grid", "3", "--rbf-centers", "0;1"}, "give rbf_grid"},
           {{"--rbf-widths", "1"}, "policy.rbf_widths: need one width per state dimension (2)"},
       }) {
    std::vector<std::string> argv = {"--env", "mountain-car", "--features", "rbf"};
    argv.insert(argv.end(), args.begin(), args.end());
    proto = Parse(argv);
    ASSERT_TRUE(proto.ok()) << proto.status();
    spec = ResolveJobSpec(JobRequestFromProto(*proto));
    EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument) << args[0];
    EXPECT_THAT(spec.status().message(), HasSubstr(message)) << args[0];
  }
}

// --preset (issue 31): field fills what the flags leave unset with the
// field's configuration; explicit flags win; paper is the default; an
// unknown name is refused naming the field; the preset survives the wire.
TEST(JobFlagsTest, ThePresetFillsOnlyWhatTheFlagsLeaveUnset) {
  const auto resolve = [](std::vector<std::string> args) {
    std::vector<std::string> argv = {"--env", "lq"};
    argv.insert(argv.end(), args.begin(), args.end());
    absl::StatusOr<v1::JobSpec> proto = Parse(argv);
    EXPECT_TRUE(proto.ok()) << proto.status();
    return ResolveJobSpec(JobRequestFromProto(*proto));
  };
  absl::StatusOr<JobSpec> field = resolve({"--preset", "field"});
  ASSERT_TRUE(field.ok()) << field.status();
  EXPECT_EQ(field->preset, "field");
  EXPECT_EQ(field->method, Method::kSysPgpe);
  EXPECT_EQ(field->sampling, Sampling::kSymmetric);
  EXPECT_EQ(field->fitness_shaping, FitnessShaping::kCenteredRanks);
  EXPECT_EQ(field->eta_init, EtaInit::kZero);
  EXPECT_EQ(field->step.kind, StepKind::kClipUp);
  EXPECT_EQ(field->step.learning_rate, 0.5);
  EXPECT_EQ(field->step.max_speed, 1.0);
  EXPECT_EQ(field->step.momentum, 0.9);
  EXPECT_EQ(field->step.tau_learning_rate, 0.1);
  EXPECT_EQ(field->step.tau_max_change, 0.2);
  EXPECT_EQ(field->samples, 50);
  EXPECT_EQ(field->iterations, 300);
  EXPECT_EQ(field->problem.obs_norm, ObsNorm::kRunning);
  EXPECT_EQ(field->problem.policy.bias, true);
  // features auto, resolved at binding: for lq (1 state dimension) the
  // normalized grid of 7 kernels; unbound (the environment not known yet),
  // still auto.
  EXPECT_EQ(field->problem.policy.features, "rbf");
  EXPECT_EQ(field->problem.policy.rbf_centers,
            (std::vector<std::vector<double>>{{-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0}}));
  absl::StatusOr<JobSpec> unbound =
      ResolveJobSpec(JobRequestFromProto(*Parse({"--env", "lq", "--preset", "field"})), nullptr);
  ASSERT_TRUE(unbound.ok()) << unbound.status();
  EXPECT_EQ(unbound->problem.policy.features, kAutoFeatures);

  // Explicit flags win, and a step rule of the user's keeps its own defaults.
  absl::StatusOr<JobSpec> mine = resolve({"--preset", "field", "--samples", "20", "--step", "adam",
                                          "--method", "pgpe", "--learning-rate", "0.05"});
  ASSERT_TRUE(mine.ok()) << mine.status();
  EXPECT_EQ(mine->samples, 20);
  EXPECT_EQ(mine->method, Method::kPgpe);
  EXPECT_EQ(mine->step.kind, StepKind::kAdam);
  EXPECT_EQ(mine->step.learning_rate, 0.05);
  EXPECT_EQ(mine->step.momentum, StepRule().momentum);
  EXPECT_EQ(mine->sampling, Sampling::kSymmetric);  // still the preset's
  EXPECT_EQ(mine->iterations, 300);
  absl::StatusOr<JobSpec> inputs = resolve(
      {"--preset", "field", "--obs-norm", "none", "--features", "identity", "--bias", "false"});
  ASSERT_TRUE(inputs.ok()) << inputs.status();
  EXPECT_EQ(inputs->problem.obs_norm, ObsNorm::kNone);
  EXPECT_EQ(inputs->problem.policy.features, "identity");
  EXPECT_EQ(inputs->problem.policy.bias, false);

  // paper is what no preset gives.
  absl::StatusOr<JobSpec> paper = resolve({"--preset", "paper"});
  absl::StatusOr<JobSpec> plain = resolve({});
  ASSERT_TRUE(paper.ok() && plain.ok());
  EXPECT_EQ(plain->preset, "paper");
  EXPECT_EQ(JobSpecToProto(*paper).DebugString(), JobSpecToProto(*plain).DebugString());
  EXPECT_EQ(plain->method, Method::kRPgpeOb);
  EXPECT_EQ(plain->samples, 10);

  // The resolved spec keeps its preset through the wire and every value it filled.
  absl::StatusOr<JobSpec> back = DecodeJobSpec(JobSpecToProto(*field));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->preset, "field");
  EXPECT_EQ(JobSpecToProto(*back).DebugString(), JobSpecToProto(*field).DebugString());

  absl::StatusOr<JobSpec> unknown = resolve({"--preset", "fast"});
  EXPECT_EQ(unknown.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(unknown.status().message(),
              HasSubstr("preset: unknown 'fast'; accepted: paper, field"));
}

TEST(JobFlagsTest, EveryFlagSetsItsField) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--name",
                                             "run1",
                                             "--env",
                                             "mountain-car",
                                             "--env-param",
                                             "mass=0.3",
                                             "--env-param",
                                             "friction=0.2",
                                             "--max-force",
                                             "2",
                                             "--method",
                                             "r-pgpe",
                                             "--samples",
                                             "20",
                                             "--horizon",
                                             "30",
                                             "--discount",
                                             "0.9",
                                             "--iterations",
                                             "7",
                                             "--seed",
                                             "18446744073709551615",
                                             "--lambda0",
                                             "1e-5",
                                             "--lambda-schedule",
                                             "fixed",
                                             "--lambda-min",
                                             "1e-9",
                                             "--lambda-max",
                                             "0.1",
                                             "--lambda-factor",
                                             "3",
                                             "--variance-gradient",
                                             "exact",
                                             "--sampling",
                                             "symmetric",
                                             "--step",
                                             "adam",
                                             "--alpha",
                                             "0.5",
                                             "--learning-rate",
                                             "0.05",
                                             "--tau-floor",
                                             "0.001",
                                             "--test-episodes",
                                             "50",
                                             "--test-interval",
                                             "2",
                                             "--record-vectors",
                                             "every:5",
                                             "--eta-init",
                                             "zero",
                                             "--initial-eta",
                                             "1,-2,3.5",
                                             "--initial-tau",
                                             "0.5",
                                             "--features",
                                             "rbf",
                                             "--bias",
                                             "true"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->name(), "run1");
  EXPECT_EQ(proto->env().name(), "mountain-car");
  EXPECT_EQ(proto->env().params().size(), 3u);
  EXPECT_EQ(proto->env().params().at("mass"), 0.3);
  EXPECT_EQ(proto->env().params().at("friction"), 0.2);
  EXPECT_EQ(proto->env().params().at("max_force"), 2.0);
  EXPECT_EQ(proto->method(), "r-pgpe");
  EXPECT_EQ(proto->samples(), 20);
  EXPECT_EQ(proto->horizon(), 30);
  EXPECT_EQ(proto->discount(), 0.9);
  EXPECT_EQ(proto->iterations(), 7);
  EXPECT_EQ(proto->seed(), 18446744073709551615ull);
  EXPECT_EQ(proto->lambda().lambda0(), 1e-5);
  EXPECT_EQ(proto->lambda().kind(), "fixed");
  EXPECT_EQ(proto->lambda().min(), 1e-9);
  EXPECT_EQ(proto->lambda().max(), 0.1);
  EXPECT_EQ(proto->lambda().factor(), 3.0);
  EXPECT_EQ(proto->variance_gradient(), "exact");
  EXPECT_EQ(proto->sampling(), "symmetric");
  EXPECT_EQ(proto->step().kind(), "adam");
  EXPECT_EQ(proto->step().alpha(), 0.5);
  EXPECT_EQ(proto->step().learning_rate(), 0.05);
  EXPECT_EQ(proto->step().tau_floor(), 0.001);
  EXPECT_EQ(proto->test_episodes(), 50);
  EXPECT_EQ(proto->test_interval(), 2);
  EXPECT_EQ(proto->record_vectors(), "every:5");
  EXPECT_EQ(proto->eta_init(), "zero");
  ASSERT_EQ(proto->initial_eta_size(), 3);
  EXPECT_EQ(proto->initial_eta(1), -2.0);
  EXPECT_EQ(proto->initial_eta(2), 3.5);
  EXPECT_EQ(proto->initial_tau(), 0.5);
  EXPECT_EQ(proto->policy().features(), "rbf");
  EXPECT_TRUE(proto->policy().has_bias());
  EXPECT_TRUE(proto->policy().bias());
}

TEST(JobFlagsTest, RecordVectorsAcceptsEachForm) {
  for (const char* value : {"all", "none", "every:1", "every:250", "auto"}) {
    absl::StatusOr<v1::JobSpec> proto = Parse({"--env", "lq", "--record-vectors", value});
    ASSERT_TRUE(proto.ok()) << value << ": " << proto.status();
    EXPECT_EQ(proto->record_vectors(), value);
  }
  absl::StatusOr<v1::JobSpec> unset = Parse({"--env", "lq"});
  ASSERT_TRUE(unset.ok()) << unset.status();
  EXPECT_EQ(unset->record_vectors(), "");
}

TEST(JobFlagsTest, RepeatedFlagTakesTheLastValue) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--env", "lq", "--samples", "4", "--samples", "6"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->samples(), 6);
}

TEST(JobFlagsTest, InitialTauListSetsTheVector) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--env", "lq", "--initial-tau", "0.5,2"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_FALSE(proto->has_initial_tau());
  ASSERT_EQ(proto->initial_tau_vector_size(), 2);
  EXPECT_EQ(proto->initial_tau_vector(1), 2.0);
}

// A bound job's spec (status --output json, Job.spec) writes its grid out;
// --rbf-grid K given over it replaces those centres and widths (else the two
// would conflict), and --rbf-widths may give widths again.
TEST(JobFlagsTest, RbfGridReplacesTheCentresAndWidthsASpecFileWroteOut) {
  const std::string path = WriteTempFile("spec_written_out.json", R"({
    "env": {"name": "mountain-car"},
    "policy": {"features": "rbf", "rbfCenters": [{"values": [-1, 0]}, {"values": [0, 1]}],
               "rbfWidths": [0.5, 0.5]}
  })");
  absl::StatusOr<v1::JobSpec> proto = Parse({"--spec", path, "--rbf-grid", "3"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().rbf_grid(), 3);
  EXPECT_EQ(proto->policy().rbf_centers_size(), 0);
  EXPECT_EQ(proto->policy().rbf_widths_size(), 0);
  proto = Parse({"--spec", path, "--rbf-grid", "3", "--rbf-widths", "0.2,0.3"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_THAT(proto->policy().rbf_widths(), ::testing::ElementsAre(0.2, 0.3));
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(*proto));
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.rbf_centers.size(), 2u);
  EXPECT_EQ(spec->problem.policy.rbf_centers[0].size(), 3u);
}

TEST(JobFlagsTest, SpecFileIsOverriddenByGivenFlags) {
  const std::string path = WriteTempFile("spec_override.json", R"({
    "name": "from-file",
    "env": {"name": "lq", "params": {"noise": 0.1}},
    "method": "pgpe",
    "samples": 20,
    "iterations": 7,
    "discount": 0.9,
    "lambda": {"lambda0": 0.001, "factor": 5},
    "initialEta": [0.25]
  })");
  absl::StatusOr<v1::JobSpec> proto =
      Parse({"--spec", path, "--samples", "8", "--env-param", "initial_std=2", "--lambda0", "0"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->name(), "from-file");
  EXPECT_EQ(proto->env().name(), "lq");
  EXPECT_EQ(proto->env().params().at("noise"), 0.1);
  EXPECT_EQ(proto->env().params().at("initial_std"), 2.0);
  EXPECT_EQ(proto->method(), "pgpe");
  EXPECT_EQ(proto->samples(), 8);
  EXPECT_EQ(proto->iterations(), 7);
  EXPECT_EQ(proto->discount(), 0.9);
  EXPECT_TRUE(proto->lambda().has_lambda0());
  EXPECT_EQ(proto->lambda().lambda0(), 0.0);
  EXPECT_EQ(proto->lambda().factor(), 5.0);
  ASSERT_EQ(proto->initial_eta_size(), 1);
  EXPECT_FALSE(proto->has_horizon());
}

TEST(JobFlagsTest, SpecFileOverridesThatInteract) {
  const std::string path = WriteTempFile("spec_interact.json", R"({
    "env": {"name": "mountain-car", "params": {"max_force": 2}},
    "initialEta": [1, 2],
    "initialTauVector": [1, 2]
  })");
  // Another environment drops the file's parameters; --eta-init drops the
  // file's initial_eta; a scalar --initial-tau drops the file's vector.
  absl::StatusOr<v1::JobSpec> proto =
      Parse({"--spec", path, "--env", "lq", "--eta-init", "zero", "--initial-tau", "3"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->env().name(), "lq");
  EXPECT_TRUE(proto->env().params().empty());
  EXPECT_EQ(proto->eta_init(), "zero");
  EXPECT_EQ(proto->initial_eta_size(), 0);
  EXPECT_EQ(proto->initial_tau(), 3.0);
  EXPECT_EQ(proto->initial_tau_vector_size(), 0);

  // The same environment keeps them, and --max-force wins over the file.
  proto = Parse({"--spec", path, "--env", "mountain-car", "--max-force", "1.5"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->env().params().at("max_force"), 1.5);
  EXPECT_EQ(proto->initial_eta_size(), 2);
}

TEST(JobFlagsTest, BadSpecFileNamesTheFlag) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--spec", testing::TempDir() + "/missing.json"});
  ASSERT_FALSE(proto.ok());
  EXPECT_EQ(proto.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(proto.status().message()), StartsWith("--spec: cannot open"));

  const std::string path = WriteTempFile("spec_bad.json", R"({"samples": "many", "bogus": 1})");
  proto = Parse({"--spec", path});
  ASSERT_FALSE(proto.ok());
  EXPECT_EQ(proto.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(proto.status().message()), StartsWith("--spec '" + path + "'"));
}

struct BadValue {
  std::string flag;
  std::string value;
  std::string message;  // the whole expected message
};

TEST(JobFlagsTest, BadNumbersAreRejectedNamingTheFlag) {
  const std::vector<BadValue> cases = {
      {"--discount", "nan", "--discount: must be a finite number, got 'nan'"},
      {"--discount", "inf", "--discount: must be a finite number, got 'inf'"},
      {"--discount", "1e999", "--discount: must be a finite number, got '1e999'"},
      {"--discount", "abc", "--discount: must be a finite number, got 'abc'"},
      {"--discount", "0.5x", "--discount: must be a finite number, got '0.5x'"},
      {"--discount", "", "--discount: must be a finite number, got ''"},
      {"--alpha", "-inf", "--alpha: must be a finite number, got '-inf'"},
      {"--lambda0", "NaN", "--lambda0: must be a finite number, got 'NaN'"},
      {"--max-force", "big", "--max-force: must be a finite number, got 'big'"},
      {"--samples", "abc", "--samples: must be an integer, got 'abc'"},
      {"--samples", "1.5", "--samples: must be an integer, got '1.5'"},
      {"--samples", "1e3", "--samples: must be an integer, got '1e3'"},
      {"--samples", "99999999999",
       "--samples: must be an integer in [-2147483648, 2147483647], got '99999999999'"},
      {"--horizon", "ten", "--horizon: must be an integer, got 'ten'"},
      {"--iterations", "5k", "--iterations: must be an integer, got '5k'"},
      {"--test-episodes", "x", "--test-episodes: must be an integer, got 'x'"},
      {"--seed", "-1", "--seed: must be an integer in [0, 18446744073709551615], got '-1'"},
      {"--seed", "abc", "--seed: must be an integer, got 'abc'"},
      {"--initial-eta", "1,,2", "--initial-eta[1]: must be a finite number, got ''"},
      {"--initial-eta", "1,nan", "--initial-eta[1]: must be a finite number, got 'nan'"},
      {"--initial-tau", "nan", "--initial-tau: must be a finite number, got 'nan'"},
      {"--env-param", "noise=nan", "--env-param noise: must be a finite number, got 'nan'"},
      {"--env-param", "noise", "--env-param: must be KEY=VALUE, got 'noise'"},
      {"--env-param", "=1", "--env-param: must be KEY=VALUE, got '=1'"},
      {"--bias", "maybe", "--bias: must be true or false, got 'maybe'"},
      {"--hidden", "64,x", "--hidden[1]: must be an integer, got 'x'"},
      {"--hidden", "64,,8", "--hidden[1]: must be an integer, got ''"},
      {"--hidden", "1.5", "--hidden[0]: must be an integer, got '1.5'"},
      {"--hidden", "", "--hidden: must be a comma-separated list of integers, got ''"},
      {"--hidden", "99999999999",
       "--hidden[0]: must be an integer in [-2147483648, 2147483647], got '99999999999'"},
      {"--rbf-grid", "five", "--rbf-grid: must be an integer, got 'five'"},
      {"--rbf-centers", "0,1;",
       "--rbf-centers[1]: must be a comma-separated list of finite "
       "numbers, got ''"},
      {"--rbf-centers", "0,x;1", "--rbf-centers[0][1]: must be a finite number, got 'x'"},
      {"--rbf-width", "inf", "--rbf-width: must be a finite number, got 'inf'"},
      {"--rbf-widths", "1,nan", "--rbf-widths[1]: must be a finite number, got 'nan'"},
      {"--output-tanh-scale", "nan", "--output-tanh-scale: must be a finite number, got 'nan'"},
      {"--output-tanh-scale", "big", "--output-tanh-scale: must be a finite number, got 'big'"},
      {"--record-vectors", "some",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got 'some'"},
      {"--record-vectors", "every:0",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got 'every:0'"},
      {"--record-vectors", "every:-2",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got "
       "'every:-2'"},
      {"--record-vectors", "every:",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got 'every:'"},
      {"--record-vectors", "every:1.5",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got "
       "'every:1.5'"},
      {"--record-vectors", "",
       "--record-vectors: must be all, none, every:K (K an integer >= 1) or auto, got ''"},
  };
  for (const BadValue& c : cases) {
    SCOPED_TRACE(c.flag + " " + c.value);
    // "--flag=value" so that values like "-inf" are not taken for flags; an
    // empty value must be a separate argument for CLI11.
    absl::StatusOr<v1::JobSpec> proto = c.value.empty()
                                            ? Parse({"--env", "lq", c.flag, c.value})
                                            : Parse({"--env", "lq", c.flag + "=" + c.value});
    ASSERT_FALSE(proto.ok());
    EXPECT_EQ(proto.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(proto.status().message(), c.message);
  }
}

TEST(JobFlagsTest, RangesAreCheckedByResolveJobSpecNamingTheField) {
  const std::vector<std::pair<std::vector<std::string>, std::string>> cases = {
      {{"--discount", "1.5"}, "discount: must be in (0, 1], got 1.5"},
      {{"--discount", "0"}, "discount: must be in (0, 1], got 0"},
      {{"--samples", "0"}, "samples: must be in [1, 1000000], got 0"},
      {{"--horizon", "0"}, "horizon: must be in [1, 1000000], got 0"},
      {{"--initial-tau", "0"}, "initial_tau: must be finite and > 0, got 0"},
      {{"--policy", "conv"}, "policy.kind: unknown 'conv'; accepted: linear, mlp"},
      {{"--policy", "mlp"}, "policy.hidden: policy.kind 'mlp' needs 1 to 16 layer widths, got 0"},
      {{"--policy", "mlp", "--hidden", "8,0"}, "policy.hidden[1]: must be in [1, 65536], got 0"},
      {{"--policy", "mlp", "--hidden", "65537"},
       "policy.hidden[0]: must be in [1, 65536], got 65537"},
      {{"--policy", "mlp", "--hidden", "8", "--output-tanh-scale", "-1"},
       "policy.output_tanh_scale: must be finite and >= 0 (0: linear output), got -1"},
      {{"--hidden", "8"},
       "policy.hidden: only for policy.kind 'mlp', got 1 widths with kind 'linear'"},
  };
  for (const auto& [args, message] : cases) {
    SCOPED_TRACE(message);
    std::vector<std::string> all = {"--env", "lq"};
    all.insert(all.end(), args.begin(), args.end());
    absl::StatusOr<v1::JobSpec> proto = Parse(all);
    ASSERT_TRUE(proto.ok()) << proto.status();
    absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(*proto));
    ASSERT_FALSE(spec.ok());
    EXPECT_EQ(spec.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(spec.status().message(), message);
  }
}

TEST(JobFlagsTest, PolicyFlagsRoundTripThroughTheProto) {
  absl::StatusOr<v1::JobSpec> proto = Parse({"--env", "mountain-car", "--policy", "mlp", "--hidden",
                                             "64, 32", "--output-tanh-scale", "2.5"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().kind(), "mlp");
  ASSERT_EQ(proto->policy().hidden_size(), 2);
  EXPECT_EQ(proto->policy().hidden(0), 64);
  EXPECT_EQ(proto->policy().hidden(1), 32);
  EXPECT_TRUE(proto->policy().has_output_tanh_scale());
  EXPECT_EQ(proto->policy().output_tanh_scale(), 2.5);
  // Unset, the MLP's fields stay unset.
  absl::StatusOr<v1::JobSpec> plain = Parse({"--env", "lq"});
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_TRUE(plain->policy().kind().empty());
  EXPECT_EQ(plain->policy().hidden_size(), 0);
  EXPECT_FALSE(plain->policy().has_output_tanh_scale());

  // proto -> domain -> proto -> domain keeps them.
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(JobRequestFromProto(*proto));
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.kind, "mlp");
  EXPECT_EQ(spec->problem.policy.hidden, (std::vector<int>{64, 32}));
  EXPECT_EQ(spec->problem.policy.output_tanh_scale, 2.5);
  absl::StatusOr<JobSpec> again = DecodeJobSpec(JobSpecToProto(*spec));
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->problem.policy.kind, "mlp");
  EXPECT_EQ(again->problem.policy.hidden, (std::vector<int>{64, 32}));
  EXPECT_EQ(again->problem.policy.output_tanh_scale, 2.5);
  // And through JSON (what --spec files and the job store hold).
  absl::StatusOr<v1::JobSpec> from_json = JobSpecProtoFromJson(ToJson(JobSpecToProto(*spec)));
  ASSERT_TRUE(from_json.ok()) << from_json.status();
  EXPECT_EQ(from_json->policy().hidden_size(), 2);
  EXPECT_EQ(from_json->policy().output_tanh_scale(), 2.5);

  // The problem flag set has them too (rpgpe evaluate).
  proto = Parse({"--env", "lq", "--policy", "mlp", "--hidden", "4", "--output-tanh-scale", "1"},
                JobFlagSet::kProblem);
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().kind(), "mlp");
  EXPECT_EQ(proto->policy().hidden_size(), 1);
  EXPECT_EQ(proto->policy().output_tanh_scale(), 1.0);
}

TEST(JobFlagsTest, PolicyFlagsOverrideTheSpecFile) {
  const std::string path = WriteTempFile("spec_mlp.json", R"({
    "env": {"name": "lq"},
    "policy": {"kind": "mlp", "hidden": [16, 16], "outputTanhScale": 3}
  })");
  // --hidden replaces the list; the file's scale stays.
  absl::StatusOr<v1::JobSpec> proto = Parse({"--spec", path, "--hidden", "8"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().kind(), "mlp");
  ASSERT_EQ(proto->policy().hidden_size(), 1);
  EXPECT_EQ(proto->policy().hidden(0), 8);
  EXPECT_EQ(proto->policy().output_tanh_scale(), 3.0);
  // --policy linear drops the MLP-only fields, so the spec stays valid.
  proto = Parse({"--spec", path, "--policy", "linear"});
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->policy().kind(), "linear");
  EXPECT_EQ(proto->policy().hidden_size(), 0);
  EXPECT_FALSE(proto->policy().has_output_tanh_scale());
  EXPECT_TRUE(ResolveJobSpec(JobRequestFromProto(*proto)).ok());
}

TEST(JobFlagsTest, ProblemSetHasOnlyProblemFlags) {
  absl::StatusOr<v1::JobSpec> proto =
      Parse({"--env", "lq", "--horizon", "5", "--discount", "0.5", "--seed", "3", "--env-param",
             "noise=0", "--features", "identity", "--bias", "false"},
            JobFlagSet::kProblem);
  ASSERT_TRUE(proto.ok()) << proto.status();
  EXPECT_EQ(proto->horizon(), 5);
  EXPECT_EQ(proto->discount(), 0.5);
  EXPECT_EQ(proto->seed(), 3u);
  EXPECT_EQ(proto->env().params().at("noise"), 0.0);
  EXPECT_FALSE(proto->policy().bias());
  EXPECT_THROW(Parse({"--env", "lq", "--samples", "5"}, JobFlagSet::kProblem), CLI::ParseError);
  EXPECT_THROW(Parse({"--spec", "x.json"}, JobFlagSet::kProblem), CLI::ParseError);
}

TEST(ParseTest, StrictNumbers) {
  EXPECT_EQ(*ParseFiniteDouble("--x", " 2.5 "), 2.5);
  EXPECT_EQ(*ParseFiniteDouble("--x", "-1e-3"), -1e-3);
  EXPECT_EQ(*ParseFiniteDouble("--x", "0x1p3"), 8.0);
  EXPECT_EQ(*ParseInt32("--x", "-5"), -5);
  EXPECT_FALSE(ParseInt32("--x", "2147483648").ok());
  EXPECT_EQ(*ParseInt64("--x", "2147483648"), 2147483648);
  EXPECT_EQ(*ParseUint64("--x", "0"), 0u);
  EXPECT_FALSE(ParseUint64("--x", "18446744073709551616").ok());
  EXPECT_TRUE(*ParseBool("--x", "TRUE"));
  EXPECT_FALSE(*ParseBool("--x", "0"));
  absl::StatusOr<std::vector<double>> list = ParseDoubleList("--x", "1, -2 ,3");
  ASSERT_TRUE(list.ok());
  EXPECT_EQ(*list, (std::vector<double>{1, -2, 3}));
  EXPECT_THAT(std::string(ParseDoubleList("--x", "").status().message()),
              HasSubstr("comma-separated"));
}

}  // namespace
}  // namespace rpgpe
