// Values and checks for tests of job stores (tests/job_store_test.cc, the
// conformance suite tests/job_store_conformance_test.cc, the fault injector's
// tests): specs, records and states distinct per iteration, matchers that
// compare domain values through their wire encoding.
//
//   CommitRange(store, id, 0, 3);          // iterations 0, 1, 2
//   ExpectCommitted(store, id, 3);         // exactly those, consistent
//   EXPECT_THAT(store.GetJob("j-0").status(), StatusIs(absl::StatusCode::kNotFound));
//
// The names are at namespace rpgpe and unique in the test group
// (tests/CMakeLists.txt: the group's files share translation units).
#ifndef RPGPE_TESTS_SUPPORT_JOB_STORE_TESTING_H_
#define RPGPE_TESTS_SUPPORT_JOB_STORE_TESTING_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "gmock/gmock.h"
#include "google/protobuf/util/message_differencer.h"
#include "gtest/gtest.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "server/job_store.h"

namespace rpgpe {

MATCHER_P(StatusIs, code, "has status code " + absl::StatusCodeToString(code)) {
  const absl::Status& status = arg;
  *result_listener << "which is " << status;
  return status.code() == code;
}

// Domain values are compared through their wire encoding (proto/convert.h;
// tests/convert_test.cc checks that it round-trips exactly).
inline v1::JobSpec Wire(const JobSpec& v) { return JobSpecToProto(v); }
inline v1::IterationRecord Wire(const IterationRecord& v) { return IterationRecordToProto(v); }
inline v1::TrainerState Wire(const TrainerState& v) { return TrainerStateToProto(v); }
inline v1::JobResult Wire(const TrainingResult& v) { return TrainingResultToProto(v); }

MATCHER_P(Equals, expected, "equals " + Wire(expected).ShortDebugString()) {
  if (google::protobuf::util::MessageDifferencer::Equals(Wire(arg), Wire(expected))) return true;
  *result_listener << "which is " << Wire(arg).ShortDebugString();
  return false;
}

// The spec of a job named `name` (the store keeps specs as given: this one
// need not be valid for training).
inline JobSpec Spec(const std::string& name) {
  JobSpec spec;
  spec.problem.env = {"lq", {{"a", 0.9}, {"b", 0.1}}};
  spec.method = Method::kRPgpeOb;
  spec.samples = 10;
  spec.iterations = 50;
  spec.problem.seed = 7 + name.size();  // distinct for names of distinct lengths
  return spec;
}

// Record and checkpoint of iteration `i`, distinct for every i.
inline IterationRecord Record(int64_t i) {
  IterationRecord record;
  record.iteration = i;
  record.before.eta = Eigen::VectorXd::Constant(1, 0.5 * i);
  record.before.tau = Eigen::VectorXd::Constant(1, 1.0 + i);
  record.after.eta = Eigen::VectorXd::Constant(1, 0.5 * i + 0.25);
  record.after.tau = Eigen::VectorXd::Constant(1, 1.0 + i);
  record.returns.resize(10);
  for (int n = 0; n < 10; ++n) record.returns[n] = -100.0 + i + 0.01 * n;
  record.mean_return = -100.0 + i;
  record.lambda = 1e-6;
  if (i % 5 == 0) record.test_return = -90.0 + i;
  return record;
}

inline TrainerState State(int64_t after_iteration) {
  TrainerState state;
  state.iteration = after_iteration + 1;
  state.dist.eta = Eigen::VectorXd::Constant(1, 0.5 * after_iteration + 0.25);
  state.dist.tau = Eigen::VectorXd::Constant(1, 1.0 + after_iteration);
  state.lambda = 1e-6;
  state.previous_mean_return = -100.0 + after_iteration;
  return state;
}

inline TrainingResult Result(std::vector<double> eta, std::vector<double> tau, double test_return,
                             int64_t iterations) {
  TrainingResult result;
  result.dist.eta = Eigen::Map<Eigen::VectorXd>(eta.data(), eta.size());
  result.dist.tau = Eigen::Map<Eigen::VectorXd>(tau.data(), tau.size());
  result.test_return = test_return;
  result.iterations = iterations;
  return result;
}

// Record i without its d-sized vectors (what a policy that does not record
// iteration i commits, and what a kScalars read returns).
inline IterationRecord Scalars(int64_t i) {
  IterationRecord record = Record(i);
  record.before = SearchDistribution();
  record.after = SearchDistribution();
  record.direction = Eigen::VectorXd();
  return record;
}

// Record i with a direction too (every d-sized field set).
inline IterationRecord RecordWithDirection(int64_t i) {
  IterationRecord record = Record(i);
  record.direction = Eigen::Vector2d(0.125 * i, -1.0 - i);
  return record;
}

// Iterations [begin, end) of `id` as one batch of a group commit.
inline IterationBatch Batch(const std::string& id, int64_t begin, int64_t end) {
  IterationBatch batch;
  batch.job_id = id;
  for (int64_t i = begin; i < end; ++i) batch.records.push_back(Record(i));
  batch.next = State(end - 1);
  return batch;
}

// Every field of two `rpgpe list` lines.
inline void ExpectSameSummary(const JobSummary& actual, const JobSummary& expected) {
  EXPECT_EQ(actual.id, expected.id);
  EXPECT_EQ(actual.name, expected.name);
  EXPECT_EQ(actual.state, expected.state);
  EXPECT_EQ(actual.iteration, expected.iteration);
  EXPECT_EQ(actual.iterations, expected.iterations);
  EXPECT_EQ(actual.env, expected.env);
  EXPECT_EQ(actual.method, expected.method);
  EXPECT_EQ(actual.mean_return, expected.mean_return);
  EXPECT_EQ(actual.test_return, expected.test_return);
  EXPECT_EQ(actual.error, expected.error);
  EXPECT_EQ(actual.best_test_return, expected.best_test_return);
  EXPECT_EQ(actual.best_iteration, expected.best_iteration);
}

inline void ExpectSameStoredJob(const StoredJob& actual, const StoredJob& expected) {
  EXPECT_EQ(actual.id, expected.id);
  EXPECT_EQ(actual.name, expected.name);
  EXPECT_THAT(actual.spec, Equals(expected.spec));
  EXPECT_EQ(actual.state, expected.state);
  EXPECT_EQ(actual.error, expected.error);
  EXPECT_EQ(actual.iterations_done, expected.iterations_done);
  ASSERT_EQ(actual.checkpoint.has_value(), expected.checkpoint.has_value());
  if (actual.checkpoint) {
    EXPECT_THAT(*actual.checkpoint, Equals(*expected.checkpoint));
  }
  ASSERT_EQ(actual.latest.has_value(), expected.latest.has_value());
  if (actual.latest) {
    EXPECT_THAT(*actual.latest, Equals(*expected.latest));
  }
  ASSERT_EQ(actual.result.has_value(), expected.result.has_value());
  if (actual.result) {
    EXPECT_THAT(*actual.result, Equals(*expected.result));
  }
  EXPECT_EQ(actual.created_unix_ms, expected.created_unix_ms);
  EXPECT_EQ(actual.updated_unix_ms, expected.updated_unix_ms);
}

// n of "j-<prefix>-<n>" (prefix: five of [0-9a-z] without i, l, o, u); -1
// when `id` has another form.
inline int64_t IdNumber(const std::string& id) {
  int64_t n = -1;
  constexpr absl::string_view kAlphabet = "0123456789abcdefghjkmnpqrstvwxyz";
  if (id.size() < 9 || id.rfind("j-", 0) != 0 || id[7] != '-') return -1;
  for (int i = 2; i < 7; ++i) {
    if (kAlphabet.find(id[i]) == absl::string_view::npos) return -1;
  }
  if (!absl::SimpleAtoi(id.substr(8), &n)) return -1;
  return n;
}

// Commits iterations [begin, end) of `id` at time 1000 + i.
inline void CommitRange(JobStore& store, const std::string& id, int64_t begin, int64_t end) {
  for (int64_t i = begin; i < end; ++i) {
    ASSERT_TRUE(store.CommitIteration(id, Record(i), State(i), 1000 + i).ok()) << i;
  }
}

// Expects the job to hold exactly iterations 0..n-1 as Record/State made
// them, with consistent checkpoint and latest record.
inline void ExpectCommitted(JobStore& store, const std::string& id, int64_t n) {
  absl::StatusOr<StoredJob> job = store.GetJob(id);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->iterations_done, n);
  if (n > 0) {
    ASSERT_TRUE(job->checkpoint.has_value());
    EXPECT_THAT(*job->checkpoint, Equals(State(n - 1)));
    ASSERT_TRUE(job->latest.has_value());
    EXPECT_THAT(*job->latest, Equals(Record(n - 1)));
  } else {
    EXPECT_FALSE(job->checkpoint.has_value());
    EXPECT_FALSE(job->latest.has_value());
  }
  absl::StatusOr<std::vector<IterationRecord>> history = store.History(id);
  ASSERT_TRUE(history.ok()) << history.status();
  ASSERT_EQ(static_cast<int64_t>(history->size()), n);
  for (int64_t i = 0; i < n; ++i) EXPECT_THAT((*history)[i], Equals(Record(i)));
}

// A group commit whose last batch is bad, and the error the store must give.
struct BadGroupCommit {
  std::vector<IterationBatch> batches;
  absl::StatusCode code;
  std::string message;
};

// Four jobs in `store` (ids id(1)..id(4)): job 2 with iterations 0 and 1,
// job 4 cancelled; and the group commits on them that must fail, each
// writing nothing (a gap, a duplicate, a gap inside a batch, a final job, an
// unknown job, a bad next state, a batch without records).
inline std::vector<BadGroupCommit> SetUpBadGroupCommits(JobStore& store,
                                                        const std::function<std::string(int)>& id) {
  for (int k = 0; k < 4; ++k) EXPECT_TRUE(store.CreateJob(Spec("a"), "a", 0).ok());
  CommitRange(store, id(2), 0, 2);
  EXPECT_TRUE(store.SetState(id(4), JobState::kCancelled, "", 1).ok());
  IterationBatch bad_next = Batch(id(3), 0, 2);
  bad_next.next = State(5);
  IterationBatch gap_inside = Batch(id(3), 0, 1);
  gap_inside.records.push_back(Record(2));
  gap_inside.next = State(2);
  IterationBatch no_records;
  no_records.job_id = id(3);
  no_records.next = State(0);
  return {
      {{Batch(id(1), 0, 2), Batch(id(2), 3, 4)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", id(2), ": iteration 3 committed out of order, expected 2")},
      {{Batch(id(1), 0, 2), Batch(id(2), 1, 3)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", id(2), ": iteration 1 committed out of order, expected 2")},
      {{Batch(id(1), 0, 2), gap_inside},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", id(3), ": iteration 2 committed out of order, expected 1")},
      {{Batch(id(1), 0, 2), Batch(id(2), 2, 3), Batch(id(4), 0, 1)},
       absl::StatusCode::kFailedPrecondition,
       absl::StrCat("job ", id(4), " is cancelled; cannot commit iteration 0")},
      {{Batch(id(1), 0, 2), Batch(id(9), 0, 1)},
       absl::StatusCode::kNotFound,
       absl::StrCat("job \'", id(9), "\' not found")},
      {{Batch(id(1), 0, 2), bad_next},
       absl::StatusCode::kInvalidArgument,
       absl::StrCat("job ", id(3),
                    ": the state after iteration 1 must continue at iteration 2, not 6")},
      {{Batch(id(1), 0, 2), no_records},
       absl::StatusCode::kInvalidArgument,
       absl::StrCat("job ", id(3), ": a batch of the group commit has no records")},
  };
}

}  // namespace rpgpe

#endif  // RPGPE_TESTS_SUPPORT_JOB_STORE_TESTING_H_
