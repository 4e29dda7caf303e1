#include "client/output/output.h"

#include <google/protobuf/descriptor.h>
#include <google/protobuf/reflection.h>

#include <algorithm>
#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "common/names.h"
#include "common/observation_norm.h"
#include "common/text.h"
#include "proto/convert.h"
#include "service/job.h"

namespace rpgpe {

namespace {

constexpr std::pair<OutputFormat, const char*> kOutputFormatNames[] = {
    {OutputFormat::kText, "text"},
    {OutputFormat::kJson, "json"},
    {OutputFormat::kCsv, "csv"},
    {OutputFormat::kTensorBoard, "tensorboard"}};
constexpr NameTable<OutputFormat> kOutputFormats{"--output", kOutputFormatNames};

}  // namespace

std::string OutputFormatName(OutputFormat format) { return kOutputFormats.Name(format); }

absl::StatusOr<OutputFormat> ParseOutputFormat(absl::string_view flag, absl::string_view text,
                                               const std::vector<OutputFormat>& accepted) {
  std::vector<std::string> names;
  for (OutputFormat format : accepted) {
    names.push_back(OutputFormatName(format));
    if (text == names.back()) return format;
  }
  return absl::InvalidArgumentError(absl::StrCat(
      flag, ": must be one of ", absl::StrJoin(names, ", "), "; got ", QuoteForMessage(text)));
}

std::string OutputFormatHelp(const std::vector<OutputFormat>& accepted) {
  std::string out;
  for (size_t i = 0; i < accepted.size(); ++i) {
    if (i > 0) absl::StrAppend(&out, i + 1 == accepted.size() ? " or " : ", ");
    absl::StrAppend(&out, OutputFormatName(accepted[i]), i == 0 ? " (default)" : "");
  }
  return absl::StrCat(out, " (docs/cli-output.md)");
}

nlohmann::json VectorToJson(const Eigen::VectorXd& v) {
  nlohmann::json out = nlohmann::json::array();
  for (Eigen::Index i = 0; i < v.size(); ++i) out.push_back(v[i]);
  return out;
}

nlohmann::json FiniteOrNull(double value) {
  return std::isfinite(value) ? nlohmann::json(value) : nlohmann::json(nullptr);
}

namespace {

using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::Reflection;

// Element `index` of repeated field `f` (index < 0: the singular value).
nlohmann::json FieldValueToJson(const Message& m, const FieldDescriptor* f, int index) {
  const Reflection* r = m.GetReflection();
  const bool rep = index >= 0;
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_INT32:
      return rep ? r->GetRepeatedInt32(m, f, index) : r->GetInt32(m, f);
    case FieldDescriptor::CPPTYPE_INT64:
      return rep ? r->GetRepeatedInt64(m, f, index) : r->GetInt64(m, f);
    case FieldDescriptor::CPPTYPE_UINT32:
      return rep ? r->GetRepeatedUInt32(m, f, index) : r->GetUInt32(m, f);
    case FieldDescriptor::CPPTYPE_UINT64:
      return rep ? r->GetRepeatedUInt64(m, f, index) : r->GetUInt64(m, f);
    case FieldDescriptor::CPPTYPE_DOUBLE:
      return FiniteOrNull(rep ? r->GetRepeatedDouble(m, f, index) : r->GetDouble(m, f));
    case FieldDescriptor::CPPTYPE_FLOAT:
      return FiniteOrNull(rep ? r->GetRepeatedFloat(m, f, index) : r->GetFloat(m, f));
    case FieldDescriptor::CPPTYPE_BOOL:
      return rep ? r->GetRepeatedBool(m, f, index) : r->GetBool(m, f);
    case FieldDescriptor::CPPTYPE_STRING:
      return rep ? r->GetRepeatedString(m, f, index) : r->GetString(m, f);
    case FieldDescriptor::CPPTYPE_ENUM: {
      std::string name = rep ? r->GetRepeatedEnum(m, f, index)->name() : r->GetEnum(m, f)->name();
      for (char& c : name) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      return name;
    }
    case FieldDescriptor::CPPTYPE_MESSAGE:
      return MessageToJson(rep ? r->GetRepeatedMessage(m, f, index) : r->GetMessage(m, f));
  }
  return nullptr;
}

}  // namespace

nlohmann::json MessageToJson(const Message& message) {
  const google::protobuf::Descriptor* d = message.GetDescriptor();
  const Reflection* r = message.GetReflection();
  if (d->full_name() == "rpgpe.v1.DoubleList") {
    const FieldDescriptor* values = d->FindFieldByName("values");
    nlohmann::json out = nlohmann::json::array();
    for (int i = 0; i < r->FieldSize(message, values); ++i) {
      out.push_back(FieldValueToJson(message, values, i));
    }
    return out;
  }
  nlohmann::json out = nlohmann::json::object();
  for (int i = 0; i < d->field_count(); ++i) {
    const FieldDescriptor* f = d->field(i);
    if (f->is_map()) {
      // Entries are messages with fields key (1) and value (2); keys here
      // are strings (EnvSpec.params).
      nlohmann::json object = nlohmann::json::object();
      for (int k = 0; k < r->FieldSize(message, f); ++k) {
        const Message& entry = r->GetRepeatedMessage(message, f, k);
        const FieldDescriptor* key = entry.GetDescriptor()->field(0);
        const FieldDescriptor* value = entry.GetDescriptor()->field(1);
        nlohmann::json k_json = FieldValueToJson(entry, key, -1);
        object[k_json.is_string() ? k_json.get<std::string>() : k_json.dump()] =
            FieldValueToJson(entry, value, -1);
      }
      out[f->name()] = std::move(object);
    } else if (f->is_repeated()) {
      nlohmann::json values = nlohmann::json::array();
      for (int k = 0; k < r->FieldSize(message, f); ++k) {
        values.push_back(FieldValueToJson(message, f, k));
      }
      out[f->name()] = std::move(values);
    } else if (f->has_presence() && !r->HasField(message, f)) {
      out[f->name()] = nullptr;
    } else {
      out[f->name()] = FieldValueToJson(message, f, -1);
    }
  }
  return out;
}

std::string FormatIterationText(const IterationRecord& record) {
  std::string line =
      absl::StrFormat("iter %3d  mean %.3f  lambda %.1e  baseline %.1f  |d| %.3g", record.iteration,
                      record.mean_return, record.lambda, record.baseline, record.direction_norm);
  if (record.test_return.has_value())
    absl::StrAppendFormat(&line, "  test %.3f", *record.test_return);
  return line;
}

const char kIterationColumnsHelp[] =
    "Columns of an iteration line (`iter K  mean M  lambda L  baseline B  |d| D  [test T]`):\n"
    "  iter      the iteration k (0-based), which sampled from the distribution rho_k\n"
    "  mean      mean of the N training returns R(theta_n), each the discounted sum\n"
    "            sum_t gamma^(t-1) r_t of one rollout with theta_n ~ rho_k\n"
    "  lambda    the variance-regularisation weight of this step (0 for pgpe, pgpe-ob)\n"
    "  baseline  the optimal baseline b-hat subtracted from the returns (eq. 8; 0 for\n"
    "            pgpe and r-pgpe, which use none)\n"
    "  |d|       Euclidean norm of the step direction d = grad J-hat - lambda grad V-hat\n"
    "            (2d entries: eta part, then tau part) before the step rule scales it\n"
    "  test      (test iterations only) J-hat(rho_k): the mean discounted return of the\n"
    "            job's fresh test episodes, theta drawn i.i.d. from rho_k (before the step)\n"
    "JSON and CSV add grad_j_norm (|grad J-hat|), v_hat (V-hat, eq. 7), total_steps\n"
    "(environment steps of the N rollouts) and seconds (wall time of the iteration).\n";

nlohmann::json RecordScalarsToJson(const IterationRecord& record) {
  nlohmann::json j;
  j["iteration"] = record.iteration;
  j["mean_return"] = record.mean_return;
  j["lambda"] = record.lambda;
  j["baseline"] = record.baseline;
  j["direction_norm"] = record.direction_norm;
  j["grad_j_norm"] = record.grad_j_norm;
  j["v_hat"] = record.v_hat;
  j["total_steps"] = record.total_steps;
  j["test_return"] =
      record.test_return.has_value() ? nlohmann::json(*record.test_return) : nlohmann::json();
  j["seconds"] = record.seconds;
  return j;
}

nlohmann::json RecordToJson(const IterationRecord& record, bool include_timing) {
  nlohmann::json j = RecordScalarsToJson(record);
  j["type"] = "iteration";
  if (!include_timing) j.erase("seconds");
  j["eta"] = VectorToJson(record.before.eta);
  j["tau"] = VectorToJson(record.before.tau);
  j["eta_next"] = VectorToJson(record.after.eta);
  j["tau_next"] = VectorToJson(record.after.tau);
  // The normalizer the iteration's rollouts used (jobs with obs_norm only).
  if (record.obs_mean.size() > 0) {
    j["obs_mean"] = VectorToJson(record.obs_mean);
    j["obs_std"] = VectorToJson(record.obs_std);
  }
  return j;
}

nlohmann::json ResultToJson(const TrainingResult& result, bool measured) {
  nlohmann::json j;
  j["type"] = "result";
  j["iterations"] = result.iterations;
  j["test_return"] = measured ? nlohmann::json(result.test_return) : nlohmann::json();
  j["eta"] = VectorToJson(result.dist.eta);
  j["tau"] = VectorToJson(result.dist.tau);
  j["best"] = result.best.has_value() ? BestToJson(*result.best) : nlohmann::json();
  return j;
}

nlohmann::json BestToJson(const BestIterate& best) {
  nlohmann::json j;
  j["iteration"] = best.iteration;
  j["test_return"] = best.test_return;
  if (best.dist.dim() > 0) {
    j["eta"] = VectorToJson(best.dist.eta);
    j["tau"] = VectorToJson(best.dist.tau);
  }
  return j;
}

namespace {

std::string FormatVector(const Eigen::VectorXd& v) {
  std::vector<std::string> entries;
  entries.reserve(v.size());
  for (Eigen::Index i = 0; i < v.size(); ++i) entries.push_back(absl::StrFormat("%.6g", v[i]));
  return absl::StrCat("[", absl::StrJoin(entries, ", "), "]");
}

}  // namespace

std::string FormatResultText(const TrainingResult& result, int test_episodes) {
  std::string out = test_episodes > 0 ? absl::StrFormat("test return over %d episodes: %.3f",
                                                        test_episodes, result.test_return)
                                      : std::string("test return: not measured (0 test episodes)");
  absl::StrAppend(&out, "\neta = ", FormatVector(result.dist.eta),
                  "\ntau = ", FormatVector(result.dist.tau));
  if (result.best.has_value()) {
    absl::StrAppendFormat(&out, "\nbest: test return %.3f at iteration %d",
                          result.best->test_return, result.best->iteration);
  }
  return out;
}

nlohmann::json JobToJson(const Job& job) {
  nlohmann::json j;
  j["id"] = job.id;
  j["name"] = job.name;
  j["state"] = JobStateName(job.state);
  j["iteration"] = job.iteration;
  j["iterations"] = job.spec.iterations;
  j["lambda"] = job.lambda;
  j["eta"] = VectorToJson(job.dist.eta);
  j["tau"] = VectorToJson(job.dist.tau);
  j["latest"] = job.latest.has_value() ? RecordScalarsToJson(*job.latest) : nlohmann::json();
  j["result"] = job.result.has_value() ? ResultToJson(*job.result, job.spec.test_episodes > 0)
                                       : nlohmann::json();
  j["error"] = job.error;
  j["reason"] = job.reason;
  j["created_unix_ms"] = job.created_unix_ms;
  j["updated_unix_ms"] = job.updated_unix_ms;
  j["spec"] = MessageToJson(JobSpecToProto(job.spec, job.name));
  j["forked_from"] = job.forked_from;
  j["first_iteration"] = job.first_iteration;
  j["best"] = job.best.has_value() ? BestToJson(*job.best) : nlohmann::json();
  // The normalizer the next iteration uses (obs_norm running), else null.
  if (job.obs_totals.count > 0) {
    const ObservationNormalizer n =
        ObservationNormalizer::FromSums(job.obs_totals, job.obs_totals.dim());
    j["normalizer"] = {{"mean", VectorToJson(n.mean())},
                       {"std", VectorToJson(n.std())},
                       {"count", job.obs_totals.count}};
  } else {
    j["normalizer"] = nullptr;
  }
  return j;
}

nlohmann::json StateEventToJson(const JobEvent& event, std::optional<int64_t> iterations) {
  nlohmann::json j;
  j["type"] = "state";
  j["id"] = event.job.id;
  j["state"] = JobStateName(event.state.value_or(event.job.state));
  j["iteration"] = event.job.iteration;
  j["iterations"] = iterations.has_value() ? nlohmann::json(*iterations) : nlohmann::json();
  j["error"] = event.job.error;
  j["reason"] = event.job.reason;
  return j;
}

nlohmann::json JobSummaryToJson(const JobSummary& s) {
  nlohmann::json j;
  j["id"] = s.id;
  j["name"] = s.name;
  j["state"] = JobStateName(s.state);
  j["iteration"] = s.iteration;
  j["iterations"] = s.iterations;
  j["env"] = s.env;
  j["method"] = s.method;
  j["mean_return"] = s.mean_return.has_value() ? nlohmann::json(*s.mean_return) : nlohmann::json();
  j["test_return"] = s.test_return.has_value() ? nlohmann::json(*s.test_return) : nlohmann::json();
  j["best_test_return"] =
      s.best_test_return.has_value() ? nlohmann::json(*s.best_test_return) : nlohmann::json();
  j["best_iteration"] =
      s.best_test_return.has_value() ? nlohmann::json(s.best_iteration) : nlohmann::json();
  j["error"] = s.error;
  return j;
}

nlohmann::json WorkerInfoToJson(const WorkerInfo& w) {
  nlohmann::json j;
  j["id"] = w.id;
  j["name"] = w.name;
  j["address"] = w.address;
  j["threads"] = w.threads;
  j["version"] = w.version;
  j["identity"] = w.identity;
  j["last_heartbeat_unix_ms"] = w.last_heartbeat_unix_ms;
  j["chunks_done"] = w.chunks_done;
  j["chunks_failed"] = w.chunks_failed;
  j["rollouts_done"] = w.rollouts_done;
  j["quarantined"] = w.quarantined;
  j["quarantine_reason"] = w.quarantine_reason;
  j["quarantined_until_unix_ms"] =
      w.quarantined ? nlohmann::json(w.quarantined_until_unix_ms) : nlohmann::json();
  j["consecutive_failures"] = w.consecutive_failures;
  j["probation_remaining"] = w.probation_remaining;
  j["environments"] = w.environments;
  return j;
}

nlohmann::json QuarantineInfoToJson(const QuarantineInfo& q) {
  return {{"identity", q.identity}, {"reason", q.reason}, {"until_unix_ms", q.until_unix_ms}};
}

nlohmann::json EnvironmentOfferToJson(const EnvironmentOffer& offer) {
  nlohmann::json j;
  j["environment"] = MessageToJson(EnvironmentInfoToProto(offer.descriptor));
  j["worker_ids"] = offer.worker_ids;
  j["worker_names"] = offer.worker_names;
  j["identities"] = offer.identities;
  j["identities_in_good_standing"] = offer.identities_in_good_standing;
  return j;
}

std::string CsvField(absl::string_view text) {
  if (text.find_first_of(",\"\r\n") == absl::string_view::npos) return std::string(text);
  std::string out = "\"";
  for (char c : text) {
    if (c == '"') out += '"';
    out += c;
  }
  return out + "\"";
}

std::string CsvDouble(std::optional<double> value) {
  if (!value.has_value()) return "";
  // nlohmann's dump is the shortest round-trip text, as in the JSON.
  return nlohmann::json(*value).dump();
}

std::string HistoryCsvHeader() {
  return "iteration,mean_return,lambda,baseline,direction_norm,grad_j_norm,v_hat,total_steps,"
         "test_return,seconds,dim,tau_min,tau_max,tau_mean";
}

std::string RecordToCsv(const IterationRecord& r) {
  const Eigen::VectorXd& tau = r.before.tau;
  const bool has_tau = tau.size() > 0;
  return absl::StrCat(
      r.iteration, ",", CsvDouble(r.mean_return), ",", CsvDouble(r.lambda), ",",
      CsvDouble(r.baseline), ",", CsvDouble(r.direction_norm), ",", CsvDouble(r.grad_j_norm), ",",
      CsvDouble(r.v_hat), ",", r.total_steps, ",", CsvDouble(r.test_return), ",",
      CsvDouble(r.seconds), ",", has_tau ? absl::StrCat(tau.size()) : "", ",",
      has_tau ? CsvDouble(tau.minCoeff()) : "", ",", has_tau ? CsvDouble(tau.maxCoeff()) : "", ",",
      has_tau ? CsvDouble(tau.mean()) : "");
}

std::string JobSummaryCsvHeader() {
  return "id,name,state,iteration,iterations,env,method,mean_return,test_return,error,"
         "best_test_return,best_iteration";
}

std::string JobSummaryToCsv(const JobSummary& s) {
  return absl::StrCat(CsvField(s.id), ",", CsvField(s.name), ",", JobStateName(s.state), ",",
                      s.iteration, ",", s.iterations, ",", CsvField(s.env), ",", CsvField(s.method),
                      ",", CsvDouble(s.mean_return), ",", CsvDouble(s.test_return), ",",
                      CsvField(s.error), ",", CsvDouble(s.best_test_return), ",",
                      s.best_test_return.has_value() ? absl::StrCat(s.best_iteration) : "");
}

nlohmann::json TraceToJson(const IterationRecord& record, uint64_t seed, int samples,
                           Sampling sampling) {
  // Regenerated one sample at a time, only when a trace is asked for.
  nlohmann::json rows = nlohmann::json::array();
  Eigen::VectorXd theta(record.before.dim());
  for (int n = 0; n < samples; ++n) {
    SampleTheta(record.before, seed, record.iteration, n, sampling, StreamId::kParameterNoise,
                theta);
    nlohmann::json row = nlohmann::json::array();
    for (Eigen::Index i = 0; i < theta.size(); ++i) row.push_back(theta[i]);
    rows.push_back(std::move(row));
  }
  nlohmann::json j;
  j["iteration"] = record.iteration;
  j["eta"] = VectorToJson(record.before.eta);
  j["tau"] = VectorToJson(record.before.tau);
  j["lambda"] = record.lambda;
  j["baseline"] = record.baseline;
  j["thetas"] = std::move(rows);
  j["returns"] = VectorToJson(record.returns);
  j["direction"] = VectorToJson(record.direction);
  j["eta_next"] = VectorToJson(record.after.eta);
  j["tau_next"] = VectorToJson(record.after.tau);
  j["mean_return"] = record.mean_return;
  j["test_return"] =
      record.test_return.has_value() ? nlohmann::json(*record.test_return) : nlohmann::json();
  return j;
}

}  // namespace rpgpe
