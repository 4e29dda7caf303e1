// Unit tests of the CLI's coordinator commands (client/commands/job_queries.h,
// client/commands/job_control.h) against an in-process fake JobService: what each
// prints (text and JSON), its exit code, and its error messages, with no
// process started. The commands' flags and their parsing end to end are
// the e2e tests' (cli_conventions_test, job_commands_test, bad_input_test).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "client/commands/job_control.h"
#include "client/commands/job_queries.h"
#include "client/output/output.h"
#include "client/remote_flags.h"
#include "common/exit_codes.h"
#include "service/job_service.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::IsEmpty;
using ::testing::StartsWith;

// Answers from what a test put in it; records what it was asked.
class FakeJobService : public JobService {
 public:
  absl::StatusOr<std::string> Submit(const JobRequest& request) override {
    submitted.push_back(request);
    return submit_answer;
  }
  absl::StatusOr<Job> GetJob(const std::string& id) override {
    auto it = jobs.find(id);
    if (it == jobs.end()) return absl::NotFoundError("NOT_FOUND: job '" + id + "' not found");
    return it->second;
  }
  absl::StatusOr<std::vector<JobSummary>> ListJobs() override { return summaries; }
  absl::StatusOr<Job> Cancel(const std::string& id) override {
    asked.push_back("cancel " + id);
    return job_answer;
  }
  absl::Status Delete(const std::string& id) override {
    asked.push_back("delete " + id);
    return delete_answer;
  }
  absl::StatusOr<Job> Resume(const std::string& id) override {
    asked.push_back("resume " + id);
    return job_answer;
  }
  absl::StatusOr<Job> Fork(const std::string& id, int64_t iterations,
                           const std::string& name) override {
    asked.push_back("fork " + id + " " + std::to_string(iterations) + " " + name);
    return job_answer;
  }
  absl::StatusOr<TrainingResult> Result(const std::string& id) override {
    asked.push_back("result " + id);
    return result_answer;
  }
  absl::Status StreamHistory(
      const std::string& id, const std::vector<std::string>& fields,
      const std::function<bool(const IterationRecord&)>& on_record) override {
    asked.push_back("history " + id);
    history_fields = fields;
    for (const IterationRecord& record : history) {
      if (!on_record(record)) return absl::CancelledError("history reading stopped");
    }
    return history_end;
  }
  absl::Status Watch(const std::string& id, int64_t from_iteration, std::optional<int64_t> tail,
                     double max_seconds,
                     const std::function<bool(const JobEvent&)>& on_event) override {
    asked.push_back("watch " + id + " from " + std::to_string(from_iteration) + " tail " +
                    (tail.has_value() ? std::to_string(*tail) : "-"));
    (void)max_seconds;
    for (const JobEvent& event : events) {
      if (!on_event(event)) return absl::CancelledError("watch stopped");
    }
    return watch_end;
  }
  absl::StatusOr<std::vector<WorkerInfo>> Workers(
      std::vector<QuarantineInfo>* quarantined_out) override {
    if (quarantined_out != nullptr) *quarantined_out = quarantined;
    return workers;
  }
  absl::StatusOr<std::vector<std::string>> ReleaseWorker(
      const std::string& identity_or_id) override {
    asked.push_back("release " + identity_or_id);
    return release_answer;
  }
  absl::StatusOr<std::string> QuarantineWorker(const std::string& worker, const std::string& reason,
                                               int64_t duration_ms, bool evict) override {
    asked.push_back(
        absl::StrCat(evict ? "evict " : "quarantine ", worker, " for ", duration_ms, ": ", reason));
    return quarantine_answer;
  }
  absl::StatusOr<std::vector<EnvironmentOffer>> Environments() override { return offers; }
  absl::StatusOr<std::string> quarantine_answer = std::string("evil@127.0.0.1");

  absl::StatusOr<std::string> submit_answer = std::string("j-7");
  std::map<std::string, Job> jobs;
  std::vector<JobSummary> summaries;
  absl::StatusOr<Job> job_answer = absl::UnimplementedError("no answer");
  absl::Status delete_answer;
  absl::StatusOr<TrainingResult> result_answer = absl::UnimplementedError("no answer");
  std::vector<IterationRecord> history;
  absl::Status history_end;
  std::vector<JobEvent> events;
  absl::Status watch_end;
  std::vector<WorkerInfo> workers;
  std::vector<QuarantineInfo> quarantined;
  absl::StatusOr<std::vector<std::string>> release_answer = std::vector<std::string>{};
  std::vector<EnvironmentOffer> offers;

  std::vector<JobRequest> submitted;
  std::vector<std::string> asked;
  std::vector<std::string> history_fields;
};

// A command's output and errors, in one format.
struct Console {
  explicit Console(OutputFormat format = OutputFormat::kText) : io{format, out, err} {}
  std::ostringstream out;
  std::ostringstream err;
  CommandIo io;
};

Job RunningJob(const std::string& id) {
  Job job;
  job.id = id;
  job.name = "demo";
  job.state = JobState::kRunning;
  job.iteration = 3;
  job.spec.iterations = 10;
  job.spec.samples = 20;
  job.spec.test_episodes = 5;
  job.spec.problem.env.name = "lq";
  return job;
}

IterationRecord Record(int64_t iteration, double mean_return) {
  IterationRecord record;
  record.iteration = iteration;
  record.mean_return = mean_return;
  return record;
}

JobSummary Summarized(const std::string& id, JobState state, const std::string& name) {
  JobSummary summary;
  summary.id = id;
  summary.state = state;
  summary.name = name;
  summary.iterations = 10;
  summary.env = "lq";
  summary.method = "r-pgpe";
  return summary;
}

std::vector<std::string> OutputLines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) lines.push_back(line);
  return lines;
}

TEST(CliCommands, SubmitPrintsTheNewId) {
  FakeJobService service;
  Console text;
  EXPECT_EQ(SubmitCommand(service, JobRequest(), text.io), kExitOk);
  EXPECT_EQ(text.out.str(), "j-7\n");
  EXPECT_EQ(service.submitted.size(), 1u);

  Console json(OutputFormat::kJson);
  EXPECT_EQ(SubmitCommand(service, JobRequest(), json.io), kExitOk);
  EXPECT_EQ(json.out.str(), "{\"id\":\"j-7\"}\n");
}

TEST(CliCommands, RejectedInputExitsWithUsageAndTheServersMessage) {
  FakeJobService service;
  service.submit_answer = absl::InvalidArgumentError("INVALID_ARGUMENT: samples: must be >= 2");
  Console console;
  EXPECT_EQ(SubmitCommand(service, JobRequest(), console.io), kExitUsage);
  EXPECT_THAT(console.out.str(), IsEmpty());
  EXPECT_EQ(console.err.str(), "error: INVALID_ARGUMENT: samples: must be >= 2\n");
}

TEST(CliCommands, StatusPrintsTheJobAndFailsForAnUnknownId) {
  FakeJobService service;
  service.jobs["j-1"] = RunningJob("j-1");
  Console text;
  EXPECT_EQ(StatusCommand(service, "j-1", text.io), kExitOk);
  EXPECT_EQ(OutputLines(text.out.str()).at(0), "job j-1 (demo): running, iteration 3/10");
  EXPECT_THAT(text.err.str(), IsEmpty());

  Console json(OutputFormat::kJson);
  EXPECT_EQ(StatusCommand(service, "j-1", json.io), kExitOk);
  EXPECT_EQ(nlohmann::json::parse(json.out.str())["id"], "j-1");

  Console missing;
  EXPECT_EQ(StatusCommand(service, "j-404", missing.io), kExitFailure);
  EXPECT_THAT(missing.out.str(), IsEmpty());
  EXPECT_EQ(missing.err.str(), "error: NOT_FOUND: job 'j-404' not found\n");
}

TEST(CliCommands, ResultAsksTheJobWhetherTheTestReturnWasMeasured) {
  FakeJobService service;
  Job job = RunningJob("j-1");
  job.spec.test_episodes = 0;
  service.jobs["j-1"] = job;
  TrainingResult result;
  result.iterations = 10;
  result.test_return = 1.5;
  result.dist.eta = Eigen::VectorXd::Constant(2, 1.0);
  result.dist.tau = Eigen::VectorXd::Constant(2, 0.5);
  service.result_answer = result;

  Console text;
  EXPECT_EQ(ResultCommand(service, "j-1", text.io), kExitOk);
  EXPECT_EQ(text.out.str(),
            "job j-1 after 10 iterations: test return 1.5\n  eta = [1, 1]\n  tau = [0.5, 0.5]\n");

  Console json(OutputFormat::kJson);
  EXPECT_EQ(ResultCommand(service, "j-1", json.io), kExitOk);
  EXPECT_TRUE(nlohmann::json::parse(json.out.str())["test_return"].is_null());

  service.result_answer = absl::FailedPreconditionError("FAILED_PRECONDITION: job running");
  Console early;
  EXPECT_EQ(ResultCommand(service, "j-1", early.io), kExitFailure);
  EXPECT_EQ(early.err.str(), "error: FAILED_PRECONDITION: job running\n");
}

TEST(CliCommands, ListFiltersByStateNameAndLimit) {
  FakeJobService service;
  service.summaries = {Summarized("j-1", JobState::kRunning, "sweep-a"),
                       Summarized("j-2", JobState::kSucceeded, "sweep-b"),
                       Summarized("j-3", JobState::kRunning, "other"),
                       Summarized("j-4", JobState::kRunning, "sweep-c")};
  absl::StatusOr<ListFilter> filter = ParseListFilter({"running"}, 1, "sweep-*");
  ASSERT_TRUE(filter.ok()) << filter.status();
  Console json(OutputFormat::kJson);
  EXPECT_EQ(ListCommand(service, *filter, json.io), kExitOk);
  const nlohmann::json items = nlohmann::json::parse(json.out.str())["items"];
  ASSERT_EQ(items.size(), 1u);
  EXPECT_EQ(items[0]["id"], "j-4");  // the newest match

  filter = ParseListFilter({}, std::nullopt, "sweep");
  ASSERT_TRUE(filter.ok());
  Console text;
  EXPECT_EQ(ListCommand(service, *filter, text.io), kExitOk);
  const std::vector<std::string> lines = OutputLines(text.out.str());
  ASSERT_EQ(lines.size(), 4u);  // the header and three jobs, oldest first
  EXPECT_THAT(lines[0], StartsWith("ID "));
  EXPECT_THAT(lines[1], StartsWith("j-1 "));
  EXPECT_THAT(lines[3], StartsWith("j-4 "));
  EXPECT_THAT(lines[1], HasSubstr("    0/10    "));

  Console csv(OutputFormat::kCsv);
  EXPECT_EQ(ListCommand(service, *filter, csv.io), kExitOk);
  EXPECT_EQ(OutputLines(csv.out.str()).at(0), JobSummaryCsvHeader());
  EXPECT_EQ(OutputLines(csv.out.str()).size(), 4u);
}

TEST(CliCommands, ListFilterNamesTheBadFlag) {
  absl::StatusOr<ListFilter> state = ParseListFilter({"running", "bogus"}, std::nullopt, "");
  EXPECT_EQ(state.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(state.status().message()),
              StartsWith("--state: unknown 'bogus'; accepted: pending"));
  absl::StatusOr<ListFilter> limit = ParseListFilter({}, 0, "");
  EXPECT_EQ(limit.status().message(), "--limit: must be >= 1, got 0");
}

TEST(CliCommands, CancelDeleteResumeAndForkPrintWhatChanged) {
  FakeJobService service;
  Job cancelled = RunningJob("j-1");
  cancelled.state = JobState::kCancelled;
  service.job_answer = cancelled;
  Console cancel;
  EXPECT_EQ(CancelCommand(service, "j-1", cancel.io), kExitOk);
  EXPECT_EQ(cancel.out.str(), "job j-1: cancelled\n");

  Console cancel_json(OutputFormat::kJson);
  EXPECT_EQ(CancelCommand(service, "j-1", cancel_json.io), kExitOk);
  EXPECT_EQ(cancel_json.out.str(), "{\"id\":\"j-1\",\"state\":\"cancelled\"}\n");

  Console deleted;
  EXPECT_EQ(DeleteCommand(service, "j-1", deleted.io), kExitOk);
  EXPECT_EQ(deleted.out.str(), "job j-1 deleted\n");
  Console deleted_json(OutputFormat::kJson);
  EXPECT_EQ(DeleteCommand(service, "j-1", deleted_json.io), kExitOk);
  EXPECT_EQ(deleted_json.out.str(), "{\"deleted\":true,\"id\":\"j-1\"}\n");

  service.job_answer = RunningJob("j-1");
  Console resumed;
  EXPECT_EQ(ResumeCommand(service, "j-1", resumed.io), kExitOk);
  EXPECT_EQ(resumed.out.str(), "job j-1: running, continues at iteration 3/10\n");

  service.job_answer = RunningJob("j-2");
  Console forked;
  EXPECT_EQ(ForkCommand(service, "j-1", 5, "more", forked.io), kExitOk);
  EXPECT_EQ(forked.out.str(), "j-2\n");
  EXPECT_THAT(service.asked, ElementsAre("cancel j-1", "cancel j-1", "delete j-1", "delete j-1",
                                         "resume j-1", "fork j-1 5 more"));
}

TEST(CliCommands, JobControlFailuresKeepTheCoordinatorsMessage) {
  FakeJobService service;
  service.delete_answer =
      absl::FailedPreconditionError("FAILED_PRECONDITION: job 'j-1' is running: cancel it first");
  Console deleted;
  EXPECT_EQ(DeleteCommand(service, "j-1", deleted.io), kExitFailure);
  EXPECT_THAT(deleted.out.str(), IsEmpty());
  EXPECT_EQ(deleted.err.str(),
            "error: FAILED_PRECONDITION: job 'j-1' is running: cancel it first\n");

  service.job_answer = absl::InvalidArgumentError("INVALID_ARGUMENT: iterations: past the limit");
  Console forked;
  EXPECT_EQ(ForkCommand(service, "j-1", 5, "", forked.io), kExitUsage);
  EXPECT_THAT(forked.err.str(), HasSubstr("iterations"));
}

TEST(CliCommands, HistoryPrintsEachRecordAsItArrives) {
  FakeJobService service;
  service.history = {Record(0, 1.0), Record(1, 2.0)};
  Console text;
  EXPECT_EQ(HistoryCommand(service, "j-1", {}, text.io), kExitOk);
  EXPECT_EQ(text.out.str(), FormatIterationText(service.history[0]) + "\n" +
                                FormatIterationText(service.history[1]) + "\n");

  Console csv(OutputFormat::kCsv);
  EXPECT_EQ(HistoryCommand(service, "j-1", {}, csv.io), kExitOk);
  EXPECT_EQ(OutputLines(csv.out.str()),
            (std::vector<std::string>{HistoryCsvHeader(), RecordToCsv(service.history[0]),
                                      RecordToCsv(service.history[1])}));

  // A failure after the first page: what arrived stays printed.
  service.history_end = absl::UnavailableError("cannot reach coordinator at 127.0.0.1:1");
  Console cut;
  EXPECT_EQ(HistoryCommand(service, "j-1", {}, cut.io), kExitFailure);
  EXPECT_EQ(OutputLines(cut.out.str()).size(), 2u);
  EXPECT_EQ(cut.err.str(), "error: cannot reach coordinator at 127.0.0.1:1\n");
}

TEST(CliCommands, HistoryFieldsAreJsonLinesOfThoseFields) {
  absl::StatusOr<std::vector<std::string>> fields =
      ParseHistoryFields(" mean_return , test_return");
  ASSERT_TRUE(fields.ok());
  EXPECT_THAT(*fields, ElementsAre("mean_return", "test_return"));
  EXPECT_THAT(std::string(ParseHistoryFields(" , ").status().message()), StartsWith("--fields: "));
  EXPECT_THAT(*ParseHistoryFields(""), IsEmpty());

  FakeJobService service;
  service.history = {Record(4, 2.5)};
  Console json(OutputFormat::kJson);
  EXPECT_EQ(HistoryCommand(service, "j-1", *fields, json.io), kExitOk);
  EXPECT_EQ(service.history_fields, *fields);
  EXPECT_EQ(json.out.str(),
            "{\"iteration\":4,\"mean_return\":2.5,\"test_return\":null,\"type\":\"iteration\"}\n");

  // Not with CSV, whose columns are fixed: refused before any call.
  service.asked.clear();
  Console csv(OutputFormat::kCsv);
  EXPECT_EQ(HistoryCommand(service, "j-1", *fields, csv.io), kExitUsage);
  EXPECT_THAT(csv.err.str(), StartsWith("error: --fields: "));
  EXPECT_THAT(service.asked, IsEmpty());
}

TEST(CliCommands, WorkersListsWorkersAndQuarantinedIdentities) {
  FakeJobService service;
  WorkerInfo worker;
  worker.id = "w-1";
  worker.address = "ipv4:127.0.0.1:4000";
  worker.name = "box";
  worker.threads = 2;
  service.workers = {worker};
  service.quarantined = {{"bad@host", "wrong answers", 0}};
  Console text;
  EXPECT_EQ(WorkersCommand(service, "", text.io), kExitOk);
  const std::vector<std::string> lines = OutputLines(text.out.str());
  ASSERT_EQ(lines.size(), 5u);
  EXPECT_THAT(lines[0], StartsWith("ID "));
  EXPECT_THAT(lines[1], StartsWith("w-1 "));
  EXPECT_THAT(lines[1], HasSubstr(" ok "));
  EXPECT_EQ(lines[4], "  bad@host (expiring): wrong answers");

  Console json(OutputFormat::kJson);
  EXPECT_EQ(WorkersCommand(service, "", json.io), kExitOk);
  const nlohmann::json parsed = nlohmann::json::parse(json.out.str());
  EXPECT_EQ(parsed["items"].size(), 1u);
  EXPECT_EQ(parsed["quarantined"].size(), 1u);
}

TEST(CliCommands, WorkersReleaseLiftsAQuarantine) {
  FakeJobService service;
  service.release_answer = std::vector<std::string>{"bad@host"};
  Console released;
  EXPECT_EQ(WorkersCommand(service, "w-1", released.io), kExitOk);
  EXPECT_EQ(released.out.str(), "released bad@host\n");
  EXPECT_THAT(service.asked, ElementsAre("release w-1"));

  service.release_answer = absl::NotFoundError("NOT_FOUND: 'w-9' is not quarantined");
  Console missing;
  EXPECT_EQ(WorkersCommand(service, "w-9", missing.io), kExitFailure);
  EXPECT_EQ(missing.err.str(), "error: NOT_FOUND: 'w-9' is not quarantined\n");
}

TEST(CliCommands, EnvsNamesWhatIsOfferedWhenTheNameIsNot) {
  FakeJobService service;
  EnvironmentOffer offer;
  offer.descriptor.name = "lq";
  offer.worker_names = {"box"};
  service.offers = {offer};
  Console all;
  EXPECT_EQ(EnvsCommand(service, "", all.io), kExitOk);
  EXPECT_THAT(OutputLines(all.out.str()).at(1), StartsWith("lq "));

  Console one;
  EXPECT_EQ(EnvsCommand(service, "lq", one.io), kExitOk);
  EXPECT_THAT(one.out.str(), HasSubstr("offered by: box"));
  EXPECT_THAT(one.out.str(), HasSubstr("no parameters"));
  EXPECT_THAT(one.out.str(), ::testing::Not(HasSubstr("reward per step")));  // no range
  service.offers[0].descriptor.reward_max = 0.0;
  Console ranged;
  EXPECT_EQ(EnvsCommand(service, "lq", ranged.io), kExitOk);
  EXPECT_THAT(ranged.out.str(), HasSubstr("\n  reward per step: <= 0\n"));

  Console missing;
  EXPECT_EQ(EnvsCommand(service, "nope", missing.io), kExitFailure);
  EXPECT_EQ(missing.err.str(),
            "error: no environment 'nope' is offered by a live worker; offered: lq\n");
  Console local;
  EXPECT_EQ(ShowOffers({}, "nope", /*local=*/true, local.io), kExitFailure);
  EXPECT_THAT(local.err.str(), HasSubstr("is offered by this rpgpe; offered: none"));
}

JobEvent StateEvent(const Job& job, JobState state) {
  JobEvent event;
  event.state = state;
  event.job = job;
  event.job.state = state;
  return event;
}

JobEvent RecordEvent(const Job& job, const IterationRecord& record) {
  JobEvent event;
  event.record = record;
  event.job = job;
  return event;
}

TEST(CliCommands, WatchFollowsTheJobToSuccess) {
  FakeJobService service;
  const Job job = RunningJob("j-1");
  Job succeeded = job;
  succeeded.result = TrainingResult();
  succeeded.result->test_return = 3.25;
  service.events = {RecordEvent(job, Record(3, 1.0)), StateEvent(succeeded, JobState::kSucceeded)};
  WatchArgs args;
  args.id = "j-1";
  Console text;
  EXPECT_EQ(WatchCommand(service, args, text.io), kExitOk);
  const std::vector<std::string> lines = OutputLines(text.out.str());
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_THAT(lines[0], StartsWith(FormatIterationText(Record(3, 1.0)) + "  [4/10]  elapsed "));
  EXPECT_EQ(lines[1], "job j-1: succeeded");
  EXPECT_EQ(lines[2], "test return 3.25");
  EXPECT_THAT(service.asked, ElementsAre("watch j-1 from 0 tail 1"));

  Console json(OutputFormat::kJson);
  args.from_iteration = 2;
  EXPECT_EQ(WatchCommand(service, args, json.io), kExitOk);
  const std::vector<std::string> objects = OutputLines(json.out.str());
  ASSERT_EQ(objects.size(), 3u);
  EXPECT_EQ(nlohmann::json::parse(objects[0])["type"], "iteration");
  EXPECT_EQ(nlohmann::json::parse(objects[1])["state"], "succeeded");
  EXPECT_EQ(nlohmann::json::parse(objects[2])["type"], "result");
  EXPECT_EQ(service.asked.back(), "watch j-1 from 2 tail -");
}

TEST(CliCommands, WatchOfAFailedJobExitsOneWithItsError) {
  FakeJobService service;
  Job failed = RunningJob("j-1");
  failed.error = "environment crashed";
  service.events = {StateEvent(failed, JobState::kFailed)};
  WatchArgs args;
  args.id = "j-1";
  Console console;
  EXPECT_EQ(WatchCommand(service, args, console.io), kExitFailure);
  EXPECT_EQ(console.out.str(), "job j-1: failed\n");
  EXPECT_EQ(console.err.str(), "job j-1 failed: environment crashed\n");
}

TEST(CliCommands, WatchGivesUpOnAnUnreachableCoordinatorAfterReconnectSeconds) {
  FakeJobService service;
  service.watch_end = absl::UnavailableError("cannot reach coordinator at 127.0.0.1:1");
  WatchArgs args;
  args.id = "j-1";
  args.reconnect_seconds = 0;
  Console console;
  EXPECT_EQ(WatchCommand(service, args, console.io), kExitFailure);
  EXPECT_THAT(console.out.str(), IsEmpty());
  EXPECT_EQ(console.err.str(),
            "coordinator unavailable; reconnecting...\n"
            "error: cannot reach coordinator at 127.0.0.1:1\n");

  service.watch_end = absl::NotFoundError("NOT_FOUND: job 'j-1' not found");
  Console missing;
  EXPECT_EQ(WatchCommand(service, args, missing.io), kExitFailure);
  EXPECT_EQ(missing.err.str(), "error: NOT_FOUND: job 'j-1' not found\n");
}

}  // namespace
}  // namespace rpgpe
