// Bad input against the real coordinator and worker binaries: every
// malformed spec or request gets the right status code and a message naming
// the field, and the coordinator keeps serving (and keeps what it stored).
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <functional>
#include <limits>
#include <sstream>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "rpgpe/v1/rpgpe.grpc.pb.h"
#include "tests/support/process.h"
#include "tests/support/session.h"

namespace rpgpe {
namespace {

using ::rpgpe::testing::BinDir;
using ::rpgpe::testing::ChildProcess;
using ::rpgpe::testing::Cluster;
using ::rpgpe::testing::CommandResult;
using ::rpgpe::testing::FakeHub;
using ::rpgpe::testing::MakeTempDir;
using ::rpgpe::testing::RawSession;
using ::rpgpe::testing::RunCommand;
using ::testing::HasSubstr;
using ::testing::Not;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

class BadInput : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    cluster_ = new Cluster(MakeTempDir("rpgpe-bad"));
    ASSERT_FALSE(cluster_->StartCoordinator().empty());
    cluster_->StartWorker(1);
    ASSERT_TRUE(cluster_->WaitForWorkers(1, 20000));
  }
  static void TearDownTestSuite() {
    delete cluster_;
    cluster_ = nullptr;
  }

  void SetUp() override {
    stub_ = v1::Coordinator::NewStub(
        grpc::CreateChannel(cluster_->address(), grpc::InsecureChannelCredentials()));
  }

  static v1::JobSpec ValidSpec() {
    v1::JobSpec spec;
    spec.mutable_env()->set_name("lq");
    spec.set_method("r-pgpe-ob");
    spec.set_samples(4);
    spec.set_iterations(2);
    spec.set_test_episodes(5);
    return spec;
  }

  grpc::Status Submit(const v1::JobSpec& spec, std::string* id = nullptr) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    v1::SubmitJobRequest request;
    *request.mutable_spec() = spec;
    v1::SubmitJobResponse response;
    grpc::Status s = stub_->SubmitJob(&context, request, &response);
    if (id != nullptr) *id = response.job_id();
    return s;
  }

  v1::Job WaitFinal(const std::string& id) {
    v1::Job job;
    for (int i = 0; i < 2000; ++i) {
      grpc::ClientContext context;
      context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
      v1::GetJobRequest request;
      request.set_job_id(id);
      if (stub_->GetJob(&context, request, &job).ok() &&
          (job.state() == v1::JOB_STATE_SUCCEEDED || job.state() == v1::JOB_STATE_FAILED ||
           job.state() == v1::JOB_STATE_CANCELLED)) {
        return job;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    ADD_FAILURE() << "job " << id << " did not finish";
    return job;
  }

  void ExpectStillServing() {
    std::string id;
    ASSERT_TRUE(Submit(ValidSpec(), &id).ok());
    EXPECT_EQ(WaitFinal(id).state(), v1::JOB_STATE_SUCCEEDED);
  }

  static Cluster* cluster_;
  std::unique_ptr<v1::Coordinator::Stub> stub_;
};

Cluster* BadInput::cluster_ = nullptr;

struct SpecCase {
  std::string name;
  std::function<void(v1::JobSpec*)> mutate;
  std::string field;  // must appear in the message
};

TEST_F(BadInput, MalformedSpecsAreInvalidArgumentNamingTheField) {
  const std::vector<SpecCase> cases = {
      {"no env", [](v1::JobSpec* s) { s->mutable_env()->set_name(""); }, "env.name"},
      {"unknown env", [](v1::JobSpec* s) { s->mutable_env()->set_name("moon-car"); }, "env.name"},
      {"unknown env param",
       [](v1::JobSpec* s) { (*s->mutable_env()->mutable_params())["gravity"] = 1; }, "env.params"},
      {"unknown method", [](v1::JobSpec* s) { s->set_method("sgd"); }, "method"},
      {"unknown variance gradient", [](v1::JobSpec* s) { s->set_variance_gradient("approx"); },
       "variance_gradient"},
      {"unknown sampling", [](v1::JobSpec* s) { s->set_sampling("sobol"); }, "sampling"},
      {"N = 0", [](v1::JobSpec* s) { s->set_samples(0); }, "samples"},
      {"N too large", [](v1::JobSpec* s) { s->set_samples(2'000'000'000); }, "samples"},
      {"odd N with symmetric sampling",
       [](v1::JobSpec* s) {
         s->set_sampling("symmetric");
         s->set_samples(5);
       },
       "samples"},
      {"T = 0", [](v1::JobSpec* s) { s->set_horizon(0); }, "horizon"},
      {"gamma = 0", [](v1::JobSpec* s) { s->set_discount(0); }, "discount"},
      {"gamma > 1", [](v1::JobSpec* s) { s->set_discount(1.5); }, "discount"},
      {"gamma NaN", [](v1::JobSpec* s) { s->set_discount(kNaN); }, "discount"},
      {"negative iterations", [](v1::JobSpec* s) { s->set_iterations(-1); }, "iterations"},
      {"tau = 0", [](v1::JobSpec* s) { s->set_initial_tau(0); }, "initial_tau"},
      {"tau NaN", [](v1::JobSpec* s) { s->set_initial_tau(kNaN); }, "initial_tau"},
      {"eta of the wrong length",
       [](v1::JobSpec* s) {
         s->add_initial_eta(1);
         s->add_initial_eta(2);
       },
       "initial_eta"},
      {"eta NaN", [](v1::JobSpec* s) { s->add_initial_eta(kNaN); }, "initial_eta[0]"},
      {"negative lambda0", [](v1::JobSpec* s) { s->mutable_lambda()->set_lambda0(-1); },
       "lambda.lambda0"},
      {"lambda0 outside the adaptive range",
       [](v1::JobSpec* s) { s->mutable_lambda()->set_lambda0(0.5); }, "lambda.lambda0"},
      {"step alpha 0", [](v1::JobSpec* s) { s->mutable_step()->set_alpha(0); }, "step.alpha"},
      {"tau floor 0", [](v1::JobSpec* s) { s->mutable_step()->set_tau_floor(0); },
       "step.tau_floor"},
      {"unknown step", [](v1::JobSpec* s) { s->mutable_step()->set_kind("newton"); }, "step.kind"},
      {"unknown features", [](v1::JobSpec* s) { s->mutable_policy()->set_features("fourier"); },
       "policy.features"},
      {"negative test episodes", [](v1::JobSpec* s) { s->set_test_episodes(-3); }, "test_episodes"},
      {"mountain-car dt < 0",
       [](v1::JobSpec* s) {
         s->mutable_env()->set_name("mountain-car");
         (*s->mutable_env()->mutable_params())["dt"] = -0.1;
       },
       "dt"},
  };
  for (const SpecCase& c : cases) {
    SCOPED_TRACE(c.name);
    v1::JobSpec spec = ValidSpec();
    c.mutate(&spec);
    grpc::Status s = Submit(spec);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << s.error_message();
    EXPECT_THAT(s.error_message(), HasSubstr(c.field));
  }
  {
    grpc::ClientContext context;
    v1::SubmitJobResponse response;
    grpc::Status s = stub_->SubmitJob(&context, v1::SubmitJobRequest(), &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_THAT(s.error_message(), HasSubstr("spec"));
  }
  ExpectStillServing();
}

TEST_F(BadInput, UnknownAndMissingJobIds) {
  for (const std::string& id : {std::string("j-999999"), std::string("nonsense")}) {
    grpc::ClientContext context;
    v1::GetJobRequest request;
    request.set_job_id(id);
    v1::Job job;
    grpc::Status s = stub_->GetJob(&context, request, &job);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << id;
    EXPECT_THAT(s.error_message(), HasSubstr(id));
  }
  grpc::ClientContext context;
  v1::Job job;
  grpc::Status s = stub_->GetJob(&context, v1::GetJobRequest(), &job);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s.error_message(), HasSubstr("job_id"));
  ExpectStillServing();
}

TEST_F(BadInput, CancellingAFinishedJobIsFailedPrecondition) {
  std::string id;
  ASSERT_TRUE(Submit(ValidSpec(), &id).ok());
  ASSERT_EQ(WaitFinal(id).state(), v1::JOB_STATE_SUCCEEDED);
  grpc::ClientContext context;
  v1::CancelJobRequest request;
  request.set_job_id(id);
  v1::Job job;
  grpc::Status s = stub_->CancelJob(&context, request, &job);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_THAT(s.error_message(), HasSubstr("already succeeded"));
  // The stored result is untouched.
  grpc::ClientContext result_context;
  v1::GetResultRequest result_request;
  result_request.set_job_id(id);
  v1::JobResult result;
  EXPECT_TRUE(stub_->GetResult(&result_context, result_request, &result).ok());
  EXPECT_EQ(result.iterations(), 2);
}

TEST_F(BadInput, EnvironmentYieldingNaNFailsTheJobWithAClearMessage) {
  // lq with theta = -1e300: s grows to inf, then a = -inf and s' = inf - inf
  // = NaN within a few steps, so the reward is NaN.
  v1::JobSpec spec = ValidSpec();
  spec.add_initial_eta(-1e300);
  spec.set_initial_tau(1e-300);
  std::string id;
  ASSERT_TRUE(Submit(spec, &id).ok());
  const v1::Job job = WaitFinal(id);
  EXPECT_EQ(job.state(), v1::JOB_STATE_FAILED);
  EXPECT_THAT(job.error(), HasSubstr("non-finite"));
  EXPECT_THAT(job.error(), HasSubstr("lq"));
  ExpectStillServing();
}

TEST_F(BadInput, MalformedWorkerSessionsEndWithAnErrorNamingTheField) {
  struct Case {
    std::string name;
    std::function<void(RawSession&)> send;
    grpc::StatusCode code;
    std::string field;
  };
  const std::vector<Case> cases = {
      {"name too long", [](RawSession& s) { s.Hello(std::string(300, 'x')); },
       grpc::StatusCode::INVALID_ARGUMENT, "hello.name"},
      {"no threads", [](RawSession& s) { s.Hello("w", 0); }, grpc::StatusCode::INVALID_ARGUMENT,
       "hello.threads"},
      {"too many threads", [](RawSession& s) { s.Hello("w", 100000); },
       grpc::StatusCode::INVALID_ARGUMENT, "hello.threads"},
      {"version too long", [](RawSession& s) { s.Hello("w", 1, std::string(100, 'v')); },
       grpc::StatusCode::INVALID_ARGUMENT, "hello.version"},
      {"no hello first",
       [](RawSession& s) {
         v1::WorkerMessage beat;
         beat.mutable_heartbeat();
         s.Write(beat);
       },
       grpc::StatusCode::FAILED_PRECONDITION, "hello"},
      {"hello twice",
       [](RawSession& s) {
         s.Hello("w");
         s.Hello("w");
       },
       grpc::StatusCode::INVALID_ARGUMENT, "twice"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    RawSession session(cluster_->address());
    c.send(session);
    const grpc::Status s = session.WaitForEnd(std::chrono::seconds(20));
    EXPECT_EQ(s.error_code(), c.code) << s.error_message();
    EXPECT_THAT(s.error_message(), HasSubstr(c.field));
  }
  // A name with a newline cannot forge a log line: it is logged sanitised.
  {
    RawSession session(cluster_->address());
    session.Hello("evil\n2026-01-01T00:00:00.000 info coordinator: job j-1 succeeded");
    ASSERT_TRUE(session.ReadUntil(v1::CoordinatorMessage::kWelcome, std::chrono::seconds(20)));
  }
  const std::string log = [&] {
    std::ifstream in(cluster_->dir() + "/coordinator.log");
    std::stringstream text;
    text << in.rdbuf();
    return text.str();
  }();
  EXPECT_THAT(log, HasSubstr("evil?2026-01-01"));
  EXPECT_THAT(log, Not(HasSubstr("evil\n")));
  ExpectStillServing();
}

// The real worker, sent malformed chunks by a coordinator of the test's own:
// each is answered with an error naming the field, and the worker goes on.
TEST(WorkerChunks, MalformedChunksAreAnsweredWithAnErrorNamingTheField) {
  FakeHub hub;
  const std::string dir = MakeTempDir("rpgpe-chunks");
  std::unique_ptr<ChildProcess> worker = ChildProcess::Start(
      {BinDir() + "/rpgpe-worker", "--coordinator", hub.address(), "--threads", "1"},
      dir + "/worker.log");
  ASSERT_TRUE(hub.WaitForHello(std::chrono::seconds(20)));
  auto chunk = [](uint64_t id) {
    v1::CoordinatorMessage m;
    v1::ChunkRequest* c = m.mutable_chunk();
    c->set_chunk_id(id);
    c->mutable_binding()->set_job_id("j-1");
    c->mutable_binding()->set_begin(0);
    c->mutable_binding()->set_end(3);
    c->mutable_problem()->mutable_env()->set_name("mountain-car");
    c->mutable_problem()->set_horizon(40);
    c->mutable_problem()->set_discount(0.95);
    c->set_sampling("iid");
    for (int i = 0; i < 12; ++i) {  // d = 12 for mountain-car's RBF policy
      c->add_eta(0);
      c->add_tau(1);
    }
    return m;
  };
  struct Case {
    std::string name;
    std::function<void(v1::ChunkRequest*)> mutate;
    std::string field;
  };
  const std::vector<Case> cases = {
      {"eta of the wrong length", [](v1::ChunkRequest* c) { c->mutable_eta()->Truncate(3); },
       "eta"},
      {"tau and eta of different lengths",
       [](v1::ChunkRequest* c) { c->mutable_tau()->Truncate(3); }, "tau"},
      {"inverted range", [](v1::ChunkRequest* c) { c->mutable_binding()->set_begin(5); }, "begin"},
      {"negative tau", [](v1::ChunkRequest* c) { c->set_tau(0, -1.0); }, "tau[0]"},
      {"negative iteration", [](v1::ChunkRequest* c) { c->mutable_binding()->set_iteration(-1); },
       "iteration"},
      {"unknown kind",
       [](v1::ChunkRequest* c) { c->mutable_binding()->set_kind(static_cast<v1::SampleKind>(9)); },
       "kind"},
      {"no problem", [](v1::ChunkRequest* c) { c->clear_problem(); }, "problem: required"},
      {"no horizon", [](v1::ChunkRequest* c) { c->mutable_problem()->set_horizon(0); }, "horizon"},
      {"unknown environment",
       [](v1::ChunkRequest* c) { c->mutable_problem()->mutable_env()->set_name("moon"); },
       "env.name"},
  };
  uint64_t id = 100;
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    v1::CoordinatorMessage m = chunk(++id);
    c.mutate(m.mutable_chunk());
    ASSERT_TRUE(hub.Send(m));
    std::optional<v1::ChunkResult> result = hub.ResultFor(id, std::chrono::seconds(20));
    ASSERT_TRUE(result.has_value());
    EXPECT_EQ(result->error_code(), static_cast<int>(absl::StatusCode::kInvalidArgument))
        << result->error_message();
    EXPECT_THAT(result->error_message(), HasSubstr(c.field));
    EXPECT_EQ(result->results_size(), 0);
  }
  // A well-formed chunk is still answered, with its binding echoed.
  ASSERT_TRUE(hub.Send(chunk(7)));
  std::optional<v1::ChunkResult> good = hub.ResultFor(7, std::chrono::seconds(20));
  ASSERT_TRUE(good.has_value());
  EXPECT_EQ(good->error_code(), 0) << good->error_message();
  EXPECT_EQ(good->results_size(), 3);
  EXPECT_EQ(good->binding().job_id(), "j-1");
  EXPECT_EQ(good->binding().end(), 3);
  worker->Signal(SIGTERM);
  EXPECT_EQ(worker->Wait(), 0);
}

TEST_F(BadInput, CliShowsTheServersMessageWithTheStatusCodeName) {
  const CommandResult r =
      RunCommand({BinDir() + "/rpgpe", "status", "j-404", "--coordinator", cluster_->address()});
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.err, HasSubstr("NOT_FOUND"));
  EXPECT_THAT(r.err, HasSubstr("j-404"));
  const CommandResult bad = RunCommand({BinDir() + "/rpgpe", "submit", "--env", "lq",
                                        "--coordinator", cluster_->address(), "--samples", "0"});
  EXPECT_NE(bad.exit_code, 0);
  EXPECT_THAT(bad.err, HasSubstr("samples"));
}

TEST(CliUnreachable, OneLineErrorNamingTheAddressWithinTheDeadline) {
  // Port 1 on loopback: nothing listens there (it is privileged and unused).
  const auto start = std::chrono::steady_clock::now();
  const CommandResult r =
      RunCommand({BinDir() + "/rpgpe", "list", "--coordinator", "127.0.0.1:1", "--timeout", "1"});
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_NE(r.exit_code, 0);
  EXPECT_THAT(r.err, HasSubstr("127.0.0.1:1"));
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
  // The deadline is 1 s; the bound only catches a CLI that ignores it
  // (gRPC's own default would wait forever with wait_for_ready).
  EXPECT_LT(seconds, 30.0);
}

}  // namespace
}  // namespace rpgpe
