// Issue 32: the resolved policy written out (ExplicitPolicySpec), exports
// of a job (service/policy_export.h) and the policy file
// (proto/policy_file.h, common/exported_policy.h), in process.
//
// The properties: the written-out policy is the same function of (theta,
// state) bit for bit and writing it out again changes nothing; an export's
// test episodes run again (RunTestEpisodes) give the job's test return at
// that iteration exactly, for the final, the best and every tested
// iteration, also after a round trip through the file's JSON; the best's
// and an iteration's export are what the history recorded; PolicyActor acts
// as the rollout does (normalize, policy, action map); bad files and
// impossible exports are refused naming the field or what is missing.
#include "proto/policy_file.h"

#include <Eigen/Core>
#include <cstdint>
#include <limits>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/action_space.h"
#include "common/exported_policy.h"
#include "common/job_spec.h"
#include "common/policy.h"
#include "common/rollout_backend.h"
#include "common/trainer.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "service/job.h"
#include "service/policy_export.h"

namespace rpgpe {
namespace {

using ::testing::HasSubstr;

Eigen::VectorXd RandomVector(std::mt19937_64& rng, int n, double scale) {
  std::normal_distribution<double> normal(0.0, scale);
  Eigen::VectorXd v(n);
  for (int i = 0; i < n; ++i) v[i] = normal(rng);
  return v;
}

// Both policies compute the same outputs, bit for bit, on random thetas
// and states (states around `centre`, `scale` wide).
void ExpectSamePolicy(const PolicySpec& a, const PolicySpec& b, const EnvironmentInfo& env,
                      const Eigen::VectorXd& centre, const Eigen::VectorXd& scale) {
  absl::StatusOr<std::unique_ptr<Policy>> pa = MakePolicy(a, env);
  absl::StatusOr<std::unique_ptr<Policy>> pb = MakePolicy(b, env);
  ASSERT_TRUE(pa.ok()) << pa.status();
  ASSERT_TRUE(pb.ok()) << pb.status();
  ASSERT_EQ((*pa)->num_params(), (*pb)->num_params());
  std::mt19937_64 rng(11);
  Eigen::VectorXd out_a((*pa)->action_dim()), out_b((*pb)->action_dim());
  for (int trial = 0; trial < 20; ++trial) {
    const Eigen::VectorXd theta = RandomVector(rng, (*pa)->num_params(), 1.0);
    const Eigen::VectorXd state =
        centre + RandomVector(rng, env.state_dim, 1.0).cwiseProduct(scale);
    (*pa)->Act(theta, state, &out_a);
    (*pb)->Act(theta, state, &out_b);
    for (int i = 0; i < out_a.size(); ++i) EXPECT_EQ(out_a[i], out_b[i]) << trial;
  }
}

void ExpectSameSpec(const PolicySpec& a, const PolicySpec& b) {
  EXPECT_EQ(a.kind, b.kind);
  EXPECT_EQ(a.features, b.features);
  EXPECT_EQ(a.bias, b.bias);
  EXPECT_EQ(a.rbf_centers, b.rbf_centers);
  EXPECT_EQ(a.rbf_width, b.rbf_width);
  EXPECT_EQ(a.rbf_widths, b.rbf_widths);
  EXPECT_EQ(a.rbf_grid, b.rbf_grid);
  EXPECT_EQ(a.hidden, b.hidden);
  EXPECT_EQ(a.output_tanh_scale, b.output_tanh_scale);
}

EnvironmentInfo Registered(const std::string& name) {
  absl::StatusOr<EnvironmentInfo> info = EnvironmentRegistry::Global().Info(name);
  EXPECT_TRUE(info.ok()) << info.status();
  return info.ok() ? *info : EnvironmentInfo{};
}

TEST(ExplicitPolicySpec, WritesOutWhatTheEnvironmentSuppliesAndIsTheSamePolicy) {
  const EnvironmentInfo car = Registered("mountain-car");
  const Eigen::Vector2d centre(-0.5, 0.0), scale(0.4, 0.8);
  struct Case {
    const char* what;
    PolicySpec spec;
  };
  PolicySpec grid;
  grid.features = "rbf";
  grid.rbf_grid = 4;
  grid.rbf_width = 0.7;
  PolicySpec mlp;
  mlp.kind = "mlp";
  mlp.hidden = {5, 3};
  mlp.output_tanh_scale = 2.0;
  PolicySpec identity;
  identity.features = "identity";
  identity.bias = true;
  for (const Case& c :
       {Case{"the environment's default grid", PolicySpec{}}, Case{"a grid over the bounds", grid},
        Case{"an MLP", mlp}, Case{"identity with a bias", identity}}) {
    SCOPED_TRACE(c.what);
    absl::StatusOr<PolicySpec> out = ExplicitPolicySpec(c.spec, car);
    ASSERT_TRUE(out.ok()) << out.status();
    EXPECT_FALSE(out->features.empty());
    EXPECT_TRUE(out->bias.has_value());
    EXPECT_EQ(out->rbf_grid, 0);
    if (out->features == "rbf") {
      EXPECT_EQ(out->rbf_centers.size(), 2u);
    }
    ExpectSamePolicy(c.spec, *out, car, centre, scale);
    absl::StatusOr<PolicySpec> again = ExplicitPolicySpec(*out, car);
    ASSERT_TRUE(again.ok()) << again.status();
    ExpectSameSpec(*again, *out);
  }
  // The default grid keeps its one width; a grid over the bounds gets the
  // spacing times rbf_width per dimension: (0.5 - -1.2) / 3 * 0.7, ...
  absl::StatusOr<PolicySpec> defaults = ExplicitPolicySpec(PolicySpec{}, car);
  ASSERT_TRUE(defaults.ok());
  EXPECT_EQ(defaults->rbf_centers, car.defaults.default_rbf_centers);
  EXPECT_TRUE(defaults->rbf_widths.empty());
  absl::StatusOr<PolicySpec> bounds = ExplicitPolicySpec(grid, car);
  ASSERT_TRUE(bounds.ok());
  ASSERT_EQ(bounds->rbf_widths.size(), 2u);
  EXPECT_DOUBLE_EQ(bounds->rbf_widths[0], (0.5 - -1.2) / 3 * 0.7);
  // Errors are MakePolicy's.
  PolicySpec bad = grid;
  bad.rbf_width = -1;
  EXPECT_THAT(ExplicitPolicySpec(bad, car).status().message(), HasSubstr("policy.rbf_width"));
}

TEST(ExplicitPolicySpec, ABoundJobRecordsItsPolicyWrittenOut) {
  JobRequest request;
  request.env.name = "mountain-car";
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  ASSERT_TRUE(spec.ok()) << spec.status();
  EXPECT_EQ(spec->problem.policy.features, "rbf");
  EXPECT_EQ(spec->problem.policy.bias, false);
  EXPECT_EQ(spec->problem.policy.rbf_centers, spec->environment.defaults.default_rbf_centers);
  // Binding again (a restart, a resume) changes nothing.
  JobSpec rebound = *spec;
  ASSERT_TRUE(BindEnvironment(spec->environment, &rebound).ok());
  ExpectSameSpec(rebound.problem.policy, spec->problem.policy);
}

// A mountain-car job with normalized states, a bias and a test every 3
// iterations, trained in process; the Job a coordinator would show for it.
struct TrainedJob {
  JobSpec spec;
  std::vector<IterationRecord> records;
  TrainingResult result;
  TrainerState state;
  Job job;
};

TrainedJob Train(int test_episodes, const std::string& record_vectors = "all") {
  JobRequest request;
  request.env.name = "mountain-car";
  request.policy.features = "identity";
  request.policy.bias = true;
  request.obs_norm = "running";
  request.samples = 8;
  request.iterations = 10;
  request.test_episodes = test_episodes;
  request.test_interval = 3;
  request.seed = 5;
  request.record_vectors = record_vectors;
  TrainedJob out;
  absl::StatusOr<JobSpec> spec = ResolveJobSpec(request);
  EXPECT_TRUE(spec.ok()) << spec.status();
  out.spec = *spec;
  InProcessBackend backend(1);
  absl::StatusOr<std::unique_ptr<Trainer>> trainer = Trainer::Create(out.spec, &backend);
  EXPECT_TRUE(trainer.ok()) << trainer.status();
  out.state = (*trainer)->InitialState();
  absl::StatusOr<TrainingResult> result =
      (*trainer)->Run(&out.state, [&](const IterationRecord& record, const TrainerState&) {
        IterationRecord kept = record;
        StripUnrecordedVectors(out.spec, &kept);
        out.records.push_back(kept);
        return absl::OkStatus();
      });
  EXPECT_TRUE(result.ok()) << result.status();
  out.result = *result;
  out.job.id = "j-test-1";
  out.job.spec = out.spec;
  out.job.state = JobState::kSucceeded;
  out.job.iteration = out.spec.iterations;
  out.job.dist = out.state.dist;
  out.job.obs_totals = out.state.obs_totals;
  out.job.result = out.result;
  if (out.result.best.has_value()) {
    out.job.best = BestIterate{out.result.best->iteration, out.result.best->test_return, {}, {}};
  }
  return out;
}

absl::StatusOr<ExportedPolicy> Export(const TrainedJob& t, const ExportRequest& request) {
  absl::StatusOr<ExportInputs> inputs = ExportInputsFor(t.job, request);
  if (!inputs.ok()) return inputs.status();
  const IterationRecord* record =
      inputs->record >= 0 ? &t.records[static_cast<size_t>(inputs->record)] : nullptr;
  return AssembleExport(t.job, *inputs, inputs->result ? &t.result : nullptr, record);
}

// The file's test episodes run again, directly and after its JSON.
void ExpectReproducesItsTest(const ExportedPolicy& policy, double expected) {
  absl::StatusOr<double> again = RunTestEpisodes(policy, policy.test_episodes);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*again, expected);
  absl::StatusOr<ExportedPolicy> read = PolicyFileFromJson(PolicyFileJson(policy));
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->dist.eta, policy.dist.eta);
  EXPECT_EQ(read->dist.tau, policy.dist.tau);
  ASSERT_TRUE(read->normalizer.has_value());
  EXPECT_EQ(read->normalizer->mean(), policy.normalizer->mean());
  EXPECT_EQ(read->normalizer->std(), policy.normalizer->std());
  ExpectSameSpec(read->problem.policy, policy.problem.policy);
  absl::StatusOr<double> from_file = RunTestEpisodes(*read, read->test_episodes);
  ASSERT_TRUE(from_file.ok()) << from_file.status();
  EXPECT_EQ(*from_file, expected);
}

TEST(PolicyExport, EveryExportRunsTheJobsTestAgainToTheLastBit) {
  const TrainedJob t = Train(/*test_episodes=*/6);
  ASSERT_EQ(t.records.size(), 10u);

  absl::StatusOr<ExportedPolicy> final_policy = Export(t, {});
  ASSERT_TRUE(final_policy.ok()) << final_policy.status();
  EXPECT_EQ(final_policy->source, ExportSource::kFinal);
  EXPECT_EQ(final_policy->iteration, 10);
  EXPECT_EQ(final_policy->test_return, t.result.test_return);
  ExpectReproducesItsTest(*final_policy, t.result.test_return);

  for (int64_t k : {0, 3, 6, 9}) {
    SCOPED_TRACE(k);
    ASSERT_TRUE(t.records[k].test_return.has_value());
    absl::StatusOr<ExportedPolicy> at_k = Export(t, {ExportSource::kIteration, k});
    ASSERT_TRUE(at_k.ok()) << at_k.status();
    // What the history recorded for iteration k.
    EXPECT_EQ(at_k->dist.eta, t.records[k].before.eta);
    EXPECT_EQ(at_k->normalizer->mean(), t.records[k].obs_mean);
    EXPECT_EQ(at_k->normalizer->std(), t.records[k].obs_std);
    EXPECT_EQ(at_k->test_return, t.records[k].test_return);
    ExpectReproducesItsTest(*at_k, *t.records[k].test_return);
  }

  ASSERT_TRUE(t.result.best.has_value());
  absl::StatusOr<ExportedPolicy> best = Export(t, {ExportSource::kBest, 0});
  ASSERT_TRUE(best.ok()) << best.status();
  EXPECT_EQ(best->iteration, t.result.best->iteration);
  ExpectReproducesItsTest(*best, t.result.best->test_return);
  if (best->iteration < 10) {
    EXPECT_EQ(best->dist.eta, t.records[best->iteration].before.eta);
    EXPECT_EQ(best->normalizer->mean(), t.records[best->iteration].obs_mean);
  }
  // A running job's best comes from its record: the same export.
  TrainedJob running = t;
  running.job.state = JobState::kRunning;
  running.job.result.reset();
  if (best->iteration < 10) {
    absl::StatusOr<ExportedPolicy> from_record = Export(running, {ExportSource::kBest, 0});
    ASSERT_TRUE(from_record.ok()) << from_record.status();
    EXPECT_EQ(from_record->dist.eta, best->dist.eta);
    EXPECT_EQ(from_record->normalizer->std(), best->normalizer->std());
  }
  // Its default is what it samples next.
  absl::StatusOr<ExportedPolicy> current = Export(running, {});
  ASSERT_TRUE(current.ok()) << current.status();
  EXPECT_EQ(current->source, ExportSource::kCurrent);
  EXPECT_EQ(current->dist.eta, t.state.dist.eta);
}

TEST(PolicyExport, ImpossibleExportsSayWhatIsMissing) {
  const TrainedJob t = Train(/*test_episodes=*/0, "none");
  auto message = [&](const ExportRequest& r) {
    absl::StatusOr<ExportedPolicy> p = Export(t, r);
    EXPECT_FALSE(p.ok());
    return std::string(p.status().message());
  };
  EXPECT_THAT(message({ExportSource::kBest, 0}), HasSubstr("test_episodes 0"));
  EXPECT_THAT(message({ExportSource::kIteration, 11}), HasSubstr("iteration: must be in [0, 10]"));
  EXPECT_THAT(message({ExportSource::kIteration, 4}),
              HasSubstr("recorded without its vectors (record_vectors none)"));
  TrainedJob unbound = t;
  unbound.job.spec.environment = EnvironmentInfo{};
  EXPECT_THAT(Export(unbound, {}).status().message(), HasSubstr("not bound to an environment"));
  TrainedJob running = t;
  running.job.state = JobState::kRunning;
  running.job.result.reset();
  EXPECT_THAT(Export(running, {ExportSource::kFinal, 0}).status().message(),
              HasSubstr("no final policy: it is running"));
}

TEST(PolicyExport, AForksBestStillItsParentsIsExportedFromTheParent) {
  TrainedJob t = Train(/*test_episodes=*/6);
  ASSERT_TRUE(t.job.best.has_value());
  t.job.state = JobState::kRunning;
  t.job.result.reset();
  t.job.forked_from = "j-parent-1";
  t.job.first_iteration = t.job.best->iteration + 1;
  t.job.iteration = t.job.first_iteration + 2;
  absl::StatusOr<ExportedPolicy> best = Export(t, {ExportSource::kBest, 0});
  EXPECT_EQ(best.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(best.status().message(), HasSubstr("of the job it was forked from, j-parent-1"));
}

TEST(PolicyExport, AResultStoredWithoutItsTotalsTakesTheFinalCheckpoints) {
  TrainedJob t = Train(/*test_episodes=*/6);
  t.result.obs_totals = ObservationSums();  // as a result stored before they were kept
  absl::StatusOr<ExportedPolicy> final_policy = Export(t, {});
  ASSERT_TRUE(final_policy.ok()) << final_policy.status();
  ExpectReproducesItsTest(*final_policy, t.result.test_return);
  t.job.obs_totals = ObservationSums();  // and nothing else kept them either
  EXPECT_THAT(Export(t, {}).status().message(), HasSubstr("were not kept"));
}

TEST(PolicyExport, AnotherBuildOfTheEnvironmentIsRefused) {
  const TrainedJob t = Train(/*test_episodes=*/3);
  absl::StatusOr<ExportedPolicy> policy = Export(t, {});
  ASSERT_TRUE(policy.ok()) << policy.status();
  ExportedPolicy other_version = *policy;
  other_version.environment.version = "2";
  EXPECT_THAT(RunTestEpisodes(other_version, 3).status().message(),
              HasSubstr("is not the one the policy was trained on"));
  ExportedPolicy other_fingerprint = *policy;
  other_fingerprint.environment.fingerprint = "p1:0000000000000000";
  EXPECT_THAT(RunMeanPolicyEpisodes(other_fingerprint, 3).status().message(),
              HasSubstr("another build of the environment"));
}

// A hand-made descriptor with a declared action space.
EnvironmentInfo Declared(int discrete) {
  EnvironmentInfo env;
  env.name = "declared";
  env.version = "1";
  env.state_dim = 3;
  env.action_dim = discrete > 0 ? 1 : 2;
  env.defaults.horizon = 10;
  env.defaults.discount = 1.0;
  env.defaults.features = "identity";
  env.discrete_actions = discrete;
  if (discrete == 0) {
    env.action_low = {-1.0, -std::numeric_limits<double>::infinity()};
    env.action_high = {1.0, 0.5};
  }
  return env;
}

ExportedPolicy HandMade(const EnvironmentInfo& env, const PolicySpec& spec, bool normalized) {
  ExportedPolicy p;
  p.job_id = "j-hand-1";
  p.environment = env;
  p.problem.env.name = env.name;
  p.problem.policy = *ExplicitPolicySpec(spec, env);
  p.problem.horizon = 10;
  p.problem.discount = 1.0;
  const int d = *PolicyDimension(p.problem.policy, env);
  std::mt19937_64 rng(3);
  p.dist.eta = RandomVector(rng, d, 1.5);
  p.dist.tau = Eigen::VectorXd::Constant(d, 0.5);
  if (normalized) {
    p.problem.obs_norm = ObsNorm::kRunning;
    p.normalizer = *ObservationNormalizer::FromMoments(Eigen::Vector3d(0.5, -1.0, 2.0),
                                                       Eigen::Vector3d(2.0, 0.25, 1.0));
  }
  return p;
}

TEST(PolicyActor, ActsAsTheRolloutDoesAndRoundTripsForEveryKind) {
  PolicySpec linear;
  PolicySpec rbf;
  rbf.features = "rbf";
  rbf.rbf_centers = {{-1, 0, 1}, {-1, 1}, {0}};
  rbf.bias = true;
  PolicySpec mlp;
  mlp.kind = "mlp";
  mlp.hidden = {4};
  for (int discrete : {0, 3}) {
    for (const PolicySpec& spec : {linear, rbf, mlp}) {
      for (bool normalized : {false, true}) {
        SCOPED_TRACE(absl::StrCat(spec.kind, " ", spec.features, " discrete ", discrete,
                                  normalized ? " normalized" : ""));
        const EnvironmentInfo env = Declared(discrete);
        const ExportedPolicy p = HandMade(env, spec, normalized);
        absl::StatusOr<ExportedPolicy> read = PolicyFileFromJson(PolicyFileJson(p));
        ASSERT_TRUE(read.ok()) << read.status();
        absl::StatusOr<std::unique_ptr<PolicyActor>> actor = PolicyActor::Create(*read);
        ASSERT_TRUE(actor.ok()) << actor.status();
        // The rollout's steps by hand: normalize, the policy, the action map.
        std::unique_ptr<Policy> policy = *MakePolicy(p.problem.policy, env);
        const ActionMap map(env);
        std::mt19937_64 rng(9);
        Eigen::VectorXd input(3), output(policy->action_dim()), expected(env.action_dim),
            got(env.action_dim), raw(policy->action_dim());
        for (int trial = 0; trial < 10; ++trial) {
          const Eigen::VectorXd state = RandomVector(rng, 3, 2.0);
          if (normalized) {
            p.normalizer->Apply(state, &input);
          } else {
            input = state;
          }
          policy->Act(p.dist.eta, input, &output);
          map.Apply(output, &expected);
          (*actor)->Act(p.dist.eta, state, &got);
          (*actor)->Output(p.dist.eta, state, &raw);
          EXPECT_EQ(got, expected);
          EXPECT_EQ(raw, output);
        }
        EXPECT_EQ((*actor)->discrete(), discrete > 0);
      }
    }
  }
}

TEST(PolicyFile, BadFilesAreRefusedNamingTheField) {
  const ExportedPolicy p = HandMade(Declared(0), PolicySpec{}, true);
  auto refused = [&](const std::function<void(v1::PolicyFile*)>& edit) {
    v1::PolicyFile file = ExportedPolicyToProto(p);
    edit(&file);
    absl::StatusOr<ExportedPolicy> read = ExportedPolicyFromProto(file);
    EXPECT_EQ(read.status().code(), absl::StatusCode::kInvalidArgument);
    return std::string(read.status().message());
  };
  EXPECT_TRUE(ExportedPolicyFromProto(ExportedPolicyToProto(p)).ok());
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->set_format("x"); }), HasSubstr("format:"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->set_format_version(2); }),
              HasSubstr("format_version: this rpgpe reads version 1, got 2"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->set_source("latest"); }), HasSubstr("source:"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) {
                f->mutable_tau()->RemoveLast();
                f->mutable_eta()->RemoveLast();
                f->set_num_params(f->eta_size());
              }),
              HasSubstr("eta: must have d = "));
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->set_tau(0, -1.0); }),
              HasSubstr("tau[0]: must be finite and > 0"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) {
                f->clear_obs_mean();
                f->clear_obs_std();
              }),
              HasSubstr("obs_mean: a policy with obs_norm running needs its normalizer"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->set_obs_std(1, 0.0); }), HasSubstr("obs_std"));
  EXPECT_THAT(refused([](v1::PolicyFile* f) { f->mutable_environment()->set_state_dim(0); }),
              HasSubstr("environment."));
  EXPECT_THAT(PolicyFileFromJson("{not json").status().message(),
              HasSubstr("not a PolicyFile JSON document"));
}

}  // namespace
}  // namespace rpgpe
