#include "service/policy_export.h"

#include <utility>

#include "absl/strings/str_cat.h"
#include "common/version.h"

namespace rpgpe {
namespace {

absl::Status Missing(const Job& job, absl::string_view what) {
  return absl::FailedPreconditionError(absl::StrCat("job ", job.id, ": ", what));
}

// The normalizer of running totals, refusing totals that were not kept (a
// job that trained has counted states; stored before they were kept, it
// would be the identity, which is not what its policy saw).
absl::StatusOr<std::optional<ObservationNormalizer>> NormalizerOfTotals(
    const Job& job, const ObservationSums& totals, int64_t iteration) {
  if (job.spec.problem.obs_norm != ObsNorm::kRunning) return std::nullopt;
  if (totals.count == 0 && iteration > 0) {
    return Missing(job, absl::StrCat("the observation statistics of iteration ", iteration,
                                     " were not kept (the job was stored by an older rpgpe)"));
  }
  return ObservationNormalizer::FromSums(totals, job.spec.environment.state_dim);
}

}  // namespace

absl::StatusOr<ExportInputs> ExportInputsFor(const Job& job, const ExportRequest& request) {
  if (job.spec.environment.state_dim < 1) {
    return Missing(job,
                   "it is not bound to an environment yet (it waits for workers offering "
                   "it): there is no policy to export");
  }
  const bool succeeded = job.state == JobState::kSucceeded && job.result.has_value();
  ExportInputs inputs;
  inputs.source =
      request.source.value_or(succeeded ? ExportSource::kFinal : ExportSource::kCurrent);
  if (inputs.source == ExportSource::kIteration) {
    const int64_t k = request.iteration;
    if (k < job.first_iteration || k > job.iteration) {
      return absl::InvalidArgumentError(absl::StrCat(
          "iteration: must be in [", job.first_iteration, ", ", job.iteration, "] (job ", job.id,
          job.first_iteration > 0 ? "'s history as a fork" : "'s iterations so far", "), got ", k));
    }
    if (k == job.iteration) {
      inputs.source = succeeded ? ExportSource::kFinal : ExportSource::kCurrent;
    } else {
      inputs.record = k;
      return inputs;
    }
  }
  switch (inputs.source) {
    case ExportSource::kFinal:
      if (!succeeded) {
        return Missing(job, absl::StrCat("it has no final policy: it is ", JobStateName(job.state),
                                         " (export what it has now without --final, or --best)"));
      }
      inputs.result = true;
      break;
    case ExportSource::kCurrent:
      if (job.dist.dim() == 0) return Missing(job, "it has not started: no distribution yet");
      break;
    case ExportSource::kBest:
      if (!job.best.has_value()) {
        return Missing(job, job.spec.test_episodes == 0
                                ? "it runs no test episodes (test_episodes 0): no best"
                                : "no test has run yet: no best so far");
      }
      if (succeeded) {
        inputs.result = true;  // the result's best keeps its vectors
      } else if (job.best->iteration < job.first_iteration) {
        // A fork's best so far is still its parent's, before its own history.
        return Missing(job, absl::StrCat("its best so far is iteration ", job.best->iteration,
                                         " of the job it was forked from, ", job.forked_from,
                                         ": export it from there"));
      } else {
        inputs.record = job.best->iteration;
      }
      break;
    case ExportSource::kIteration:
      break;
  }
  return inputs;
}

absl::StatusOr<ExportedPolicy> AssembleExport(const Job& job, const ExportInputs& inputs,
                                              const TrainingResult* result,
                                              const IterationRecord* record) {
  ExportedPolicy out;
  out.rpgpe_version = VersionString();
  out.job_id = job.id;
  out.job_name = job.name;
  out.source = inputs.source;
  out.test_episodes = job.spec.test_episodes;
  out.problem = job.spec.problem;
  out.environment = job.spec.environment;
  // Jobs bound by an older rpgpe record their policy as given: written out
  // here as the environment completes it (the same policy).
  absl::StatusOr<PolicySpec> policy = ExplicitPolicySpec(out.problem.policy, out.environment);
  if (!policy.ok()) return policy.status();
  out.problem.policy = *std::move(policy);

  ObservationSums totals;
  if (inputs.record >= 0) {
    if (record == nullptr || record->iteration != inputs.record) {
      return absl::InternalError(
          absl::StrCat("export of job ", job.id, ": record ", inputs.record, " not given"));
    }
    if (record->before.dim() == 0) {
      return Missing(job, absl::StrCat("iteration ", record->iteration,
                                       " was recorded without its vectors (record_vectors ",
                                       RecordVectorsName(job.spec.record_vectors),
                                       "): its distribution is not kept",
                                       inputs.source == ExportSource::kBest
                                           ? "; a succeeded job's result keeps its best"
                                           : ""));
    }
    out.iteration = record->iteration;
    out.dist = record->before;
    out.test_return = record->test_return;
    if (job.spec.problem.obs_norm == ObsNorm::kRunning) {
      absl::StatusOr<ObservationNormalizer> normalizer =
          ObservationNormalizer::FromMoments(record->obs_mean, record->obs_std);
      if (!normalizer.ok() || record->obs_mean.size() != job.spec.environment.state_dim) {
        return Missing(job, absl::StrCat("iteration ", record->iteration,
                                         " was recorded without its normalizer (by an older "
                                         "rpgpe)"));
      }
      out.normalizer = *std::move(normalizer);
    }
    if (inputs.source == ExportSource::kBest && job.best.has_value()) {
      out.test_return = job.best->test_return;
    }
  } else if (inputs.source == ExportSource::kCurrent) {
    out.iteration = job.iteration;
    out.dist = job.dist;
    totals = job.obs_totals;
  } else {
    if (result == nullptr) {
      return absl::InternalError(absl::StrCat("export of job ", job.id, ": result not given"));
    }
    if (inputs.source == ExportSource::kBest) {
      if (!result->best.has_value() || result->best->dist.dim() == 0) {
        return Missing(job,
                       "its result came without the best's distribution (a result stored before "
                       "best-so-far, or one larger than the coordinator's message limit, "
                       "--max-message-mb)");
      }
      out.iteration = result->best->iteration;
      out.dist = result->best->dist;
      out.test_return = result->best->test_return;
      totals = result->best->obs_totals;
    } else {
      out.iteration = result->iterations;
      out.dist = result->dist;
      if (job.spec.test_episodes > 0) out.test_return = result->test_return;
      totals = result->obs_totals;
      // A result stored before results kept their totals: the final
      // checkpoint's (the job's) are the same ones.
      if (totals.count == 0 && job.iteration == result->iterations) totals = job.obs_totals;
    }
  }
  if (inputs.record < 0) {
    absl::StatusOr<std::optional<ObservationNormalizer>> normalizer =
        NormalizerOfTotals(job, totals, out.iteration);
    if (!normalizer.ok()) return normalizer.status();
    out.normalizer = *std::move(normalizer);
  }
  if (absl::Status s = ValidateExportedPolicy(out); !s.ok()) {
    return absl::InternalError(absl::StrCat("export of job ", job.id, ": ", s.message()));
  }
  return out;
}

absl::StatusOr<ExportedPolicy> ExportPolicy(JobService& jobs, const std::string& id,
                                            const ExportRequest& request) {
  absl::StatusOr<Job> job = jobs.GetJob(id);
  if (!job.ok()) return job.status();
  absl::StatusOr<ExportInputs> inputs = ExportInputsFor(*job, request);
  if (!inputs.ok()) return inputs.status();
  std::optional<TrainingResult> result;
  if (inputs->result) {
    absl::StatusOr<TrainingResult> r = jobs.Result(id);
    if (!r.ok()) return r.status();
    result = *std::move(r);
  }
  std::optional<IterationRecord> record;
  if (inputs->record >= 0) {
    absl::StatusOr<IterationRecord> r = jobs.Record(id, inputs->record);
    if (!r.ok()) return r.status();
    record = *std::move(r);
  }
  return AssembleExport(*job, *inputs, result ? &*result : nullptr, record ? &*record : nullptr);
}

}  // namespace rpgpe
