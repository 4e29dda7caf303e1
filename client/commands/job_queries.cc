#include "client/commands/job_queries.h"

#include <algorithm>
#include <limits>
#include <ostream>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "client/command.h"
#include "client/output/output.h"
#include "common/environment.h"
#include "common/job_spec.h"
#include "common/names.h"
#include "common/observation_norm.h"
#include "common/policy.h"
#include "proto/convert.h"
#include "rpgpe/v1/rpgpe.pb.h"
#include "service/job.h"

namespace rpgpe {
namespace {

std::string Summary(const Eigen::VectorXd& v) {
  std::string out = "[";
  const Eigen::Index shown = std::min<Eigen::Index>(v.size(), 6);
  for (Eigen::Index i = 0; i < shown; ++i) {
    absl::StrAppend(&out, i ? ", " : "", absl::StrFormat("%.4g", v[i]));
  }
  if (v.size() > shown) absl::StrAppend(&out, ", ... (", v.size(), " in all)");
  return out + "]";
}

// The policy the job's workers build, as its bound spec writes it out
// (ExplicitPolicySpec), e.g. "linear, features rbf (3 x 4 centres, width 1),
// bias false, d = 12"; an unbound spec shows what it asks for.
std::string PolicyText(const JobSpec& spec) {
  PolicySpec policy = spec.problem.policy;
  if (spec.environment.state_dim > 0) {
    // A job bound by an older rpgpe records its policy as given.
    if (absl::StatusOr<PolicySpec> written = ExplicitPolicySpec(policy, spec.environment);
        written.ok()) {
      policy = *std::move(written);
    }
  }
  std::string out = policy.kind;
  if (!policy.hidden.empty())
    absl::StrAppend(&out, " (hidden ", absl::StrJoin(policy.hidden, ","), ")");
  absl::StrAppend(&out, ", features ",
                  policy.features.empty() ? "(the environment's)" : policy.features);
  if (!policy.rbf_centers.empty()) {
    std::vector<std::string> sizes;
    for (const std::vector<double>& c : policy.rbf_centers) sizes.push_back(absl::StrCat(c.size()));
    absl::StrAppend(&out, " (", absl::StrJoin(sizes, " x "), " centres");
    if (policy.rbf_widths.empty()) {
      absl::StrAppend(&out, ", width ", absl::StrFormat("%g", policy.rbf_width));
    } else {
      std::vector<std::string> widths;
      for (double w : policy.rbf_widths) widths.push_back(absl::StrFormat("%.3g", w));
      absl::StrAppend(&out, ", widths ", absl::StrJoin(widths, ","));
    }
    absl::StrAppend(&out, ")");
  }
  if (policy.bias.has_value()) absl::StrAppend(&out, ", bias ", *policy.bias ? "true" : "false");
  if (absl::StatusOr<int> d = ParameterDimension(spec); spec.environment.state_dim > 0 && d.ok()) {
    absl::StrAppend(&out, ", d = ", *d);
  }
  return out;
}

// The declared action space ("" when nothing is declared).
std::string ActionsText(const EnvironmentInfo& env) {
  if (env.discrete_actions > 0) {
    return absl::StrCat("Discrete(", env.discrete_actions, "): the index of the largest of ",
                        env.discrete_actions, " outputs");
  }
  if (env.action_low.empty() && env.action_high.empty()) return "";
  std::vector<std::string> sides;
  for (int i = 0; i < env.action_dim; ++i) {
    const double low = i < static_cast<int>(env.action_low.size())
                           ? env.action_low[i]
                           : -std::numeric_limits<double>::infinity();
    const double high = i < static_cast<int>(env.action_high.size())
                            ? env.action_high[i]
                            : std::numeric_limits<double>::infinity();
    sides.push_back(absl::StrFormat("[%g, %g]", low, high));
  }
  return absl::StrCat("clipped to ", absl::StrJoin(sides, " x "));
}

void PrintStatusText(const Job& job, std::ostream& out) {
  out << "job " << job.id << (job.name.empty() ? "" : " (" + job.name + ")") << ": "
      << JobStateName(job.state) << ", iteration " << job.iteration << "/" << job.spec.iterations
      << "\n";
  out << "  " << job.spec.problem.env.name << " " << MethodName(job.spec.method)
      << " N=" << job.spec.samples << " T=" << job.spec.problem.horizon
      << " seed=" << job.spec.problem.seed
      << (job.spec.preset.empty() ? "" : " preset=" + job.spec.preset) << "\n";
  if (job.spec.preset == kPresetField) {  // what the preset resolved to
    out << "  sampling " << SamplingName(job.spec.sampling) << ", eta_init "
        << EtaInitName(job.spec.eta_init) << "\n";
  }
  // What the environment completed (features "auto" too; a job not yet
  // bound still shows what it asked for).
  out << "  policy " << PolicyText(job.spec) << "\n";
  if (const std::string actions = ActionsText(job.spec.environment); !actions.empty()) {
    out << "  actions " << actions << "\n";
  }
  // The field's configuration (issue 17), only when used.
  const StepRule& step = job.spec.step;
  if (step.kind == StepKind::kClipUp) {
    out << "  step clipup: step size " << absl::StrFormat("%g", step.learning_rate) << ", momentum "
        << absl::StrFormat("%g", step.momentum) << ", max speed "
        << absl::StrFormat("%g", step.max_speed) << ", tau learning rate "
        << absl::StrFormat("%g", step.tau_learning_rate) << ", tau max change "
        << absl::StrFormat("%g", step.tau_max_change) << "\n";
  }
  if (job.spec.fitness_shaping != FitnessShaping::kNone) {
    out << "  fitness shaping " << FitnessShapingName(job.spec.fitness_shaping) << "\n";
  }
  if (job.spec.problem.obs_norm != ObsNorm::kNone) {
    out << "  observation normalization " << ObsNormName(job.spec.problem.obs_norm);
    if (job.obs_totals.count > 0) {
      // The normalizer the next iteration uses (observation_norm.h).
      const ObservationNormalizer normalizer =
          ObservationNormalizer::FromSums(job.obs_totals, job.obs_totals.dim());
      out << ": mean " << Summary(normalizer.mean()) << ", std " << Summary(normalizer.std())
          << " (" << job.obs_totals.count << " states)";
    }
    out << "\n";
  }
  if (!job.forked_from.empty()) {
    out << "  forked from " << job.forked_from << " at iteration " << job.first_iteration << "\n";
  }
  if (job.latest.has_value()) out << "  latest: " << FormatIterationText(*job.latest) << "\n";
  if (job.dist.dim() > 0) {
    out << "  lambda " << absl::StrFormat("%.1e", job.lambda) << "\n";
    out << "  eta = " << Summary(job.dist.eta) << "\n";
    out << "  tau = " << Summary(job.dist.tau) << "\n";
  }
  if (job.result.has_value()) {
    out << "  test return " << absl::StrFormat("%.6g", job.result->test_return) << "\n";
  }
  if (job.best.has_value()) {
    out << "  best test return " << absl::StrFormat("%.6g", job.best->test_return)
        << " at iteration " << job.best->iteration << "\n";
  }
  if (!job.reason.empty()) out << "  " << job.reason << "\n";
  if (!job.error.empty()) out << "  error: " << job.error << "\n";
  out << std::flush;
}

// `record`'s fields named in `fields` (and iteration) as a JSON object, by
// their names in rpgpe.v1.IterationRecord; an unset test_return is null.
nlohmann::json SelectedFieldsToJson(const IterationRecord& record,
                                    const std::vector<std::string>& fields) {
  const v1::IterationRecord proto = IterationRecordToProto(record);
  const google::protobuf::Reflection* reflection = proto.GetReflection();
  nlohmann::json out;
  out["type"] = "iteration";
  out["iteration"] = record.iteration;
  for (const std::string& name : fields) {
    const google::protobuf::FieldDescriptor* field = proto.GetDescriptor()->FindFieldByName(name);
    if (field == nullptr) continue;  // the server rejected unknown names already
    if (field->is_repeated()) {
      nlohmann::json values = nlohmann::json::array();
      for (int i = 0; i < reflection->FieldSize(proto, field); ++i) {
        values.push_back(reflection->GetRepeatedDouble(proto, field, i));
      }
      out[name] = std::move(values);
    } else if (field->has_presence() && !reflection->HasField(proto, field)) {
      out[name] = nullptr;
    } else if (field->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_INT64) {
      out[name] = reflection->GetInt64(proto, field);
    } else {
      out[name] = reflection->GetDouble(proto, field);
    }
  }
  return out;
}

// `text` matches glob `pattern` ('*' any run, '?' one character) as a whole.
bool GlobMatch(absl::string_view pattern, absl::string_view text) {
  size_t p = 0, t = 0, star = absl::string_view::npos, mark = 0;
  while (t < text.size()) {
    if (p < pattern.size() && (pattern[p] == '?' || pattern[p] == text[t])) {
      ++p;
      ++t;
    } else if (p < pattern.size() && pattern[p] == '*') {
      star = p++;
      mark = t;
    } else if (star != absl::string_view::npos) {
      p = star + 1;
      t = ++mark;
    } else {
      return false;
    }
  }
  while (p < pattern.size() && pattern[p] == '*') ++p;
  return p == pattern.size();
}

bool NameMatches(const std::string& pattern, const std::string& name) {
  if (pattern.empty()) return true;
  if (pattern.find_first_of("*?") == std::string::npos) {
    return name.find(pattern) != std::string::npos;
  }
  return GlobMatch(pattern, name);
}

std::string TimeLeft(int64_t until_unix_ms) {
  const int64_t left_ms = until_unix_ms - absl::ToUnixMillis(absl::Now());
  return left_ms <= 0 ? "expiring" : absl::StrFormat("%ds left", (left_ms + 999) / 1000);
}

void PrintOffers(const std::vector<EnvironmentOffer>& offers, const std::string& name,
                 std::ostream& out) {
  if (name.empty()) {
    out << absl::StrFormat("%-14s %-8s %-20s %-6s %-6s %-8s %s\n", "NAME", "VERSION", "FINGERPRINT",
                           "STATE", "ACTION", "HORIZON", "WORKERS");
    for (const EnvironmentOffer& o : offers) {
      const EnvironmentInfo& e = o.descriptor;
      out << absl::StrFormat("%-14s %-8s %-20s %-6d %-6d %-8d %s\n", e.name, e.version,
                             e.fingerprint, e.state_dim, e.action_dim, e.defaults.horizon,
                             absl::StrJoin(o.worker_names, ", "));
    }
    out << "\n`rpgpe envs NAME` shows an environment's parameters (set them with "
           "--env-param NAME=VALUE)\n";
    return;
  }
  for (const EnvironmentOffer& o : offers) {
    const EnvironmentInfo& e = o.descriptor;
    if (e.name != name) continue;
    out << e.name << " " << e.version << " (" << e.fingerprint << "): " << e.description
        << "\n  state " << e.state_dim << ", action " << e.action_dim << "; default horizon "
        << e.defaults.horizon << ", discount " << e.defaults.discount << ", features "
        << e.defaults.features << (e.defaults.bias ? " with a bias" : "")
        << "\n  offered by: " << absl::StrJoin(o.worker_names, ", ") << "\n";
    if (e.has_reward_range()) {  // as a parameter's range: "in [1, 2]", "<= 0"
      out << "  reward per step: "
          << DescribeRange({.name = "", .min = e.reward_min, .max = e.reward_max, .doc = ""})
          << "\n";
    }
    if (e.discrete_actions > 0) {
      out << "  actions: Discrete(" << e.discrete_actions << "), the index of the largest of "
          << e.discrete_actions << " policy outputs\n";
    } else if (!e.action_low.empty()) {
      std::vector<std::string> ranges;
      for (size_t i = 0; i < e.action_low.size(); ++i) {
        ranges.push_back(DescribeRange(
            {.name = "", .min = e.action_low[i], .max = e.action_high[i], .doc = ""}));
      }
      out << "  actions clipped to: " << absl::StrJoin(ranges, "; ") << "\n";
    }
    if (e.params.empty()) {
      out << "  no parameters\n";
      continue;
    }
    out << absl::StrFormat("  %-24s %-10s %-20s %s\n", "PARAMETER", "DEFAULT", "RANGE", "MEANING");
    for (const EnvParam& p : e.params) {
      out << absl::StrFormat("  %-24s %-10g %-20s %s\n", p.name, p.default_value, DescribeRange(p),
                             p.doc);
    }
  }
}

}  // namespace

int StatusCommand(JobService& jobs, const std::string& id, const CommandIo& io) {
  return ReportJob(jobs.GetJob(id), io, &PrintStatusText);
}

int ResultCommand(JobService& jobs, const std::string& id, const CommandIo& io) {
  absl::StatusOr<TrainingResult> result = jobs.Result(id);
  if (!result.ok()) return FailCall(result.status(), io.err);
  if (io.format == OutputFormat::kJson) {
    // Whether the test return was measured (0 test episodes: null).
    absl::StatusOr<Job> job = jobs.GetJob(id);
    if (!job.ok()) return FailCall(job.status(), io.err);
    io.out << ResultToJson(*result, job->spec.test_episodes > 0).dump() << std::endl;
  } else {
    io.out << "job " << id << " after " << result->iterations << " iterations: test return "
           << absl::StrFormat("%.6g", result->test_return)
           << "\n  eta = " << Summary(result->dist.eta) << "\n  tau = " << Summary(result->dist.tau)
           << "\n";
    if (result->best.has_value()) {
      io.out << "  best: test return " << absl::StrFormat("%.6g", result->best->test_return)
             << " at iteration " << result->best->iteration
             << "\n  best eta = " << Summary(result->best->dist.eta) << "\n";
    }
    io.out << std::flush;
  }
  return kExitOk;
}

absl::StatusOr<std::vector<std::string>> ParseHistoryFields(const std::string& text) {
  std::vector<std::string> fields;
  for (absl::string_view field : absl::StrSplit(text, ',', absl::SkipWhitespace())) {
    fields.push_back(std::string(absl::StripAsciiWhitespace(field)));
  }
  if (!text.empty() && fields.empty()) {
    return absl::InvalidArgumentError(
        "--fields: a comma-separated list of IterationRecord field names, got ''");
  }
  return fields;
}

// Streams the history page by page: each page's lines are printed as it
// arrives, so a long history starts printing at once and memory stays at
// one page.
int HistoryCommand(JobService& jobs, const std::string& id, const std::vector<std::string>& fields,
                   const CommandIo& io) {
  const OutputFormat format = io.format;
  if (!fields.empty() && format == OutputFormat::kCsv) {
    return FailCall(
        absl::InvalidArgumentError(
            "--fields: prints JSON lines, not with --output csv (whose columns are fixed)"),
        io.err);
  }
  if (format == OutputFormat::kCsv) io.out << HistoryCsvHeader() << "\n";
  absl::Status status = jobs.StreamHistory(id, fields, [&](const IterationRecord& record) {
    if (!fields.empty()) {
      io.out << SelectedFieldsToJson(record, fields).dump() << "\n";
    } else if (format == OutputFormat::kJson) {
      io.out << RecordToJson(record, /*include_timing=*/true).dump() << "\n";
    } else if (format == OutputFormat::kCsv) {
      io.out << RecordToCsv(record) << "\n";
    } else {
      io.out << FormatIterationText(record) << "\n";
    }
    return true;
  });
  io.out << std::flush;
  if (!status.ok()) return FailCall(status, io.err);
  return kExitOk;
}

absl::StatusOr<ListFilter> ParseListFilter(const std::vector<std::string>& states,
                                           std::optional<int64_t> limit, std::string name) {
  ListFilter filter;
  for (const std::string& text : states) {
    absl::StatusOr<JobState> state = ParseJobState(text);
    if (!state.ok()) {
      return absl::InvalidArgumentError(absl::StrCat("--", state.status().message()));
    }
    filter.states.push_back(*state);
  }
  if (limit.has_value() && *limit < 1) {
    return absl::InvalidArgumentError(absl::StrCat("--limit: must be >= 1, got ", *limit));
  }
  filter.limit = limit;
  filter.name = std::move(name);
  return filter;
}

int ListCommand(JobService& service, const ListFilter& filter, const CommandIo& io) {
  absl::StatusOr<std::vector<JobSummary>> all = service.ListJobs();
  if (!all.ok()) return FailCall(all.status(), io.err);
  // Filtered here: ListJobs has no filter. The coordinator lists in
  // creation order.
  std::vector<JobSummary> jobs;
  for (JobSummary& job : *all) {
    if (!filter.states.empty() &&
        std::find(filter.states.begin(), filter.states.end(), job.state) == filter.states.end()) {
      continue;
    }
    if (!NameMatches(filter.name, job.name)) continue;
    jobs.push_back(std::move(job));
  }
  if (filter.limit.has_value() && static_cast<int64_t>(jobs.size()) > *filter.limit) {
    jobs.erase(jobs.begin(), jobs.end() - *filter.limit);
  }
  if (io.format == OutputFormat::kJson) {
    nlohmann::json items = nlohmann::json::array();
    for (const JobSummary& job : jobs) items.push_back(JobSummaryToJson(job));
    io.out << nlohmann::json{{"items", std::move(items)}}.dump() << std::endl;
    return kExitOk;
  }
  if (io.format == OutputFormat::kCsv) {
    io.out << JobSummaryCsvHeader() << "\n";
    for (const JobSummary& job : jobs) io.out << JobSummaryToCsv(job) << "\n";
    io.out << std::flush;
    return kExitOk;
  }
  io.out << absl::StrFormat("%-14s %-20s %-12s %-14s %-10s %12s %12s %16s  %s\n", "ID", "STATE",
                            "ITERATION", "ENV", "METHOD", "MEAN RETURN", "TEST RETURN",
                            "BEST (ITERATION)", "NAME");
  auto number = [](std::optional<double> v) {
    return v.has_value() ? absl::StrFormat("%.4g", *v) : std::string("-");
  };
  for (const JobSummary& job : jobs) {
    const std::string best =
        job.best_test_return.has_value()
            ? absl::StrFormat("%.4g (%d)", *job.best_test_return, job.best_iteration)
            : std::string("-");
    io.out << absl::StrFormat("%-14s %-20s %5d/%-6d %-14s %-10s %12s %12s %16s  %s\n", job.id,
                              JobStateName(job.state), job.iteration, job.iterations, job.env,
                              job.method, number(job.mean_return), number(job.test_return), best,
                              job.name);
  }
  io.out << std::flush;
  return kExitOk;
}

namespace {

int QuarantineCommand(JobService& jobs, const WorkersAction& action, const CommandIo& io) {
  const bool evict = !action.evict.empty();
  absl::StatusOr<std::string> identity = jobs.QuarantineWorker(
      evict ? action.evict : action.quarantine, action.reason, action.duration_ms, evict);
  if (!identity.ok()) return FailCall(identity.status(), io.err);
  if (io.format == OutputFormat::kJson) {
    io.out << nlohmann::json{{"quarantined", *identity}, {"evicted", evict}}.dump() << std::endl;
    return kExitOk;
  }
  if (evict) {
    io.out << "evicted " << action.evict << "; its identity " << *identity << " is quarantined";
  } else {
    io.out << "quarantined " << action.quarantine;
    if (*identity != action.quarantine) io.out << " (identity " << *identity << ")";
  }
  io.out << " (`rpgpe workers --release " << *identity << "` lifts it)" << std::endl;
  return kExitOk;
}

}  // namespace

int WorkersCommand(JobService& jobs, const WorkersAction& action, const CommandIo& io) {
  const int actions = !action.release.empty() + !action.quarantine.empty() + !action.evict.empty();
  if (actions > 1) {
    return FailCall(absl::InvalidArgumentError(
                        "--release, --quarantine, --evict: at most one of them per call"),
                    io.err);
  }
  if (!action.quarantine.empty() || !action.evict.empty()) {
    return QuarantineCommand(jobs, action, io);
  }
  if (!action.reason.empty() || action.duration_ms != 0) {
    return FailCall(
        absl::InvalidArgumentError("--reason, --for-ms: only with --quarantine or --evict"),
        io.err);
  }
  const std::string& release = action.release;
  if (!release.empty()) {
    absl::StatusOr<std::vector<std::string>> released = jobs.ReleaseWorker(release);
    if (!released.ok()) return FailCall(released.status(), io.err);
    if (io.format == OutputFormat::kJson) {
      io.out << nlohmann::json{{"released", *released}}.dump() << std::endl;
      return kExitOk;
    }
    for (const std::string& identity : *released) io.out << "released " << identity << "\n";
    io.out << std::flush;
    return kExitOk;
  }
  std::vector<QuarantineInfo> quarantined;
  absl::StatusOr<std::vector<WorkerInfo>> workers = jobs.Workers(&quarantined);
  if (!workers.ok()) return FailCall(workers.status(), io.err);
  if (io.format == OutputFormat::kJson) {
    // One object: the live workers and the quarantined identities.
    nlohmann::json items = nlohmann::json::array();
    for (const WorkerInfo& w : *workers) items.push_back(WorkerInfoToJson(w));
    nlohmann::json held = nlohmann::json::array();
    for (const QuarantineInfo& q : quarantined) held.push_back(QuarantineInfoToJson(q));
    io.out << nlohmann::json{{"items", std::move(items)}, {"quarantined", std::move(held)}}.dump()
           << std::endl;
    return kExitOk;
  }
  io.out << absl::StrFormat("%-14s %-22s %-8s %-10s %-10s %-10s %-12s %-10s %s\n", "ID", "ADDRESS",
                            "THREADS", "CHUNKS", "FAILED", "ROLLOUTS", "STATE", "VERSION", "NAME");
  for (const WorkerInfo& w : *workers) {
    io.out << absl::StrFormat("%-14s %-22s %-8d %-10d %-10d %-10d %-12s %-10s %s\n", w.id,
                              w.address, w.threads, w.chunks_done, w.chunks_failed, w.rollouts_done,
                              w.quarantined               ? "QUARANTINED"
                              : w.probation_remaining > 0 ? "probation"
                                                          : "ok",
                              w.version.empty() ? "-" : w.version, w.name);
  }
  if (!quarantined.empty()) {
    io.out << "\nquarantined identities (`rpgpe workers --release IDENTITY` lifts one):\n";
    for (const QuarantineInfo& q : quarantined) {
      io.out << "  " << q.identity << " (" << TimeLeft(q.until_unix_ms) << "): " << q.reason
             << "\n";
    }
  }
  io.out << std::flush;
  return kExitOk;
}

int ShowOffers(const std::vector<EnvironmentOffer>& offers, const std::string& name, bool local,
               const CommandIo& io) {
  if (!name.empty() && std::none_of(offers.begin(), offers.end(), [&](const EnvironmentOffer& o) {
        return o.descriptor.name == name;
      })) {
    std::vector<std::string> names;
    for (const EnvironmentOffer& o : offers) names.push_back(o.descriptor.name);
    return FailCall(absl::NotFoundError(absl::StrCat(
                        "no environment ", QuoteForMessage(name), " is offered",
                        local ? " by this rpgpe" : " by a live worker",
                        "; offered: ", names.empty() ? "none" : absl::StrJoin(names, ", "))),
                    io.err);
  }
  if (io.format == OutputFormat::kJson) {
    // One object; with NAME, its one offer (or its offers at several versions).
    nlohmann::json items = nlohmann::json::array();
    for (const EnvironmentOffer& o : offers) {
      if (name.empty() || o.descriptor.name == name) {
        items.push_back(EnvironmentOfferToJson(o));
      }
    }
    io.out << nlohmann::json{{"items", std::move(items)}}.dump() << "\n";
  } else {
    PrintOffers(offers, name, io.out);
  }
  io.out << std::flush;
  return kExitOk;
}

int EnvsCommand(JobService& jobs, const std::string& name, const CommandIo& io) {
  absl::StatusOr<std::vector<EnvironmentOffer>> offers = jobs.Environments();
  if (!offers.ok()) return FailCall(offers.status(), io.err);
  return ShowOffers(*offers, name, /*local=*/false, io);
}

}  // namespace rpgpe
