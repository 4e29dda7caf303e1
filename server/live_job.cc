#include "server/live_job.h"

#include <algorithm>
#include <utility>

namespace rpgpe {
namespace {

// The fields a StoredJob and a LiveJob name alike, copied into a Job: the
// one place a job's status is assembled. `iteration` is the stored job's
// iterations done or the live job's published; `latest` the last record.
// For a LiveJob the caller holds its mu (ToJob's annotation); the analysis
// cannot follow a template parameter's lock.
template <typename J>
Job AssembleJob(const J& from, int64_t iteration, const TrainerState* checkpoint,
                const IterationRecord* latest) ABSL_NO_THREAD_SAFETY_ANALYSIS {
  Job job;
  job.id = from.id;
  job.name = from.name;
  job.spec = from.spec;
  job.state = from.state;
  job.iteration = iteration;
  if (checkpoint != nullptr) {
    job.dist = checkpoint->dist;
    job.lambda = checkpoint->lambda;
    job.obs_totals = checkpoint->obs_totals;
  } else {
    job.lambda = from.spec.lambda.lambda0;
  }
  if (latest != nullptr) job.latest = WithoutVectors(*latest);
  job.error = from.error;
  job.result = from.result;
  // A result stored before results kept their totals has none: the final
  // checkpoint's are the same.
  if (from.result.has_value() && from.result->obs_totals.count > 0) {
    job.obs_totals = from.result->obs_totals;
  }
  // The best so far, without its vectors (JobResult.best has them).
  if (const std::optional<BestIterate>* best = BestSoFar(from.result, checkpoint);
      best != nullptr && best->has_value()) {
    job.best = BestIterate{(*best)->iteration, (*best)->test_return, {}, {}};
  }
  job.created_unix_ms = from.created_unix_ms;
  job.updated_unix_ms = from.updated_unix_ms;
  job.forked_from = from.forked_from;
  job.first_iteration = from.first_iteration;
  return job;
}

}  // namespace

std::shared_ptr<LiveJob> NewLiveJob(const StoredJob& stored) {
  auto job = std::make_shared<LiveJob>();
  job->id = stored.id;
  job->name = stored.name;
  job->created_unix_ms = stored.created_unix_ms;
  job->first_iteration = stored.first_iteration;
  job->forked_from = stored.forked_from;
  absl::MutexLock lock(&job->mu);
  job->spec = stored.spec;
  job->state = stored.state;
  job->error = stored.error;
  job->updated_unix_ms = stored.updated_unix_ms;
  job->published = stored.iterations_done;
  job->committed = stored.iterations_done;
  job->ring_first = stored.iterations_done;
  if (stored.checkpoint.has_value()) {
    job->checkpoint = std::make_shared<const TrainerState>(*stored.checkpoint);
  }
  if (stored.latest.has_value()) {
    job->ring.push_back(std::make_shared<const IterationRecord>(*stored.latest));
    job->ring_first = stored.latest->iteration;
    job->ring_bytes = RecordBytes(*stored.latest);
  }
  job->result = stored.result;
  return job;
}

Job ToJob(const StoredJob& stored) {
  return AssembleJob(stored, stored.iterations_done,
                     stored.checkpoint.has_value() ? &*stored.checkpoint : nullptr,
                     stored.latest.has_value() ? &*stored.latest : nullptr);
}

LiveJobSnapshot SnapshotOf(const LiveJob& live, std::string reason) {
  LiveJobSnapshot s;
  s.id = live.id;
  s.name = live.name;
  s.spec = live.spec;
  s.state = live.state;
  s.published = live.published;
  s.checkpoint = live.checkpoint;
  if (!live.ring.empty()) s.latest = live.ring.back();
  s.error = live.error;
  if (!IsFinal(live.state)) s.reason = std::move(reason);
  s.result = live.result;
  s.created_unix_ms = live.created_unix_ms;
  s.updated_unix_ms = live.updated_unix_ms;
  s.forked_from = live.forked_from;
  s.first_iteration = live.first_iteration;
  return s;
}

Job ToJob(const LiveJobSnapshot& snapshot) {
  Job job =
      AssembleJob(snapshot, snapshot.published, snapshot.checkpoint.get(), snapshot.latest.get());
  job.reason = snapshot.reason;
  return job;
}

Job ToJob(const LiveJob& live, std::string reason) {
  return ToJob(SnapshotOf(live, std::move(reason)));
}

namespace {

// AssembleJob's summary fields only.
template <typename J>
Job AssembleSummary(const J& from, int64_t iteration,
                    const TrainerState* checkpoint) ABSL_NO_THREAD_SAFETY_ANALYSIS {
  Job job;
  job.id = from.id;
  job.state = from.state;
  job.iteration = iteration;
  job.lambda = checkpoint != nullptr ? checkpoint->lambda : from.spec.lambda.lambda0;
  job.error = from.error;
  job.created_unix_ms = from.created_unix_ms;
  job.updated_unix_ms = from.updated_unix_ms;
  return job;
}

}  // namespace

Job ToJobSummary(const StoredJob& stored) {
  return AssembleSummary(stored, stored.iterations_done,
                         stored.checkpoint.has_value() ? &*stored.checkpoint : nullptr);
}

Job ToJobSummary(const LiveJob& live, std::string reason) {
  Job job = AssembleSummary(live, live.published, live.checkpoint.get());
  if (!IsFinal(live.state)) job.reason = std::move(reason);
  return job;
}

JobSummary SummarizeLiveJob(const LiveJob& live) {
  // The latest test iteration among the records held in memory.
  std::optional<double> test_return;
  for (auto r = live.ring.rbegin(); r != live.ring.rend() && !test_return.has_value(); ++r) {
    test_return = (*r)->test_return;
  }
  return SummarizeJob(live, live.published, live.ring.empty() ? nullptr : live.ring.back().get(),
                      test_return);
}

int64_t RecordBytes(const IterationRecord& r) {
  const int64_t doubles = r.returns.size() + r.direction.size() + 2 * r.before.eta.size() +
                          2 * r.after.eta.size() + r.obs_mean.size() + r.obs_std.size();
  return 256 + 8 * doubles;
}

IterationRecord WithoutVectors(const IterationRecord& record) {
  IterationRecord out;
  out.iteration = record.iteration;
  out.returns = record.returns;
  out.total_steps = record.total_steps;
  out.mean_return = record.mean_return;
  out.lambda = record.lambda;
  out.baseline = record.baseline;
  out.v_hat = record.v_hat;
  out.grad_j_norm = record.grad_j_norm;
  out.direction_norm = record.direction_norm;
  out.test_return = record.test_return;
  out.seconds = record.seconds;
  // The normalizer (2 state_dim doubles) is a scalar field's size, stored in
  // the record's row, not with the d-sized vectors.
  out.obs_mean = record.obs_mean;
  out.obs_std = record.obs_std;
  return out;
}

void PublishRecord(LiveJob* job, IterationRecord record,
                   std::shared_ptr<const TrainerState> checkpoint) {
  job->ring_bytes += RecordBytes(record);
  job->ring.push_back(std::make_shared<const IterationRecord>(std::move(record)));
  ++job->published;
  job->checkpoint = std::move(checkpoint);
}

void PublishRecord(LiveJob* job, IterationRecord record, const TrainerState& checkpoint) {
  PublishRecord(job, std::move(record), std::make_shared<const TrainerState>(checkpoint));
}

void TrimRing(LiveJob* job) {
  while (job->ring.size() > 1 && job->ring_first < job->committed && job->ring_bytes > kRingBytes) {
    job->ring_bytes -= RecordBytes(*job->ring.front());
    job->ring.pop_front();
    ++job->ring_first;
  }
}

void DropUncommitted(LiveJob* job) {
  job->published = job->committed;
  while (job->ring_first + static_cast<int64_t>(job->ring.size()) > job->published &&
         !job->ring.empty()) {
    job->ring_bytes -= RecordBytes(*job->ring.back());
    job->ring.pop_back();
  }
}

std::vector<std::shared_ptr<const IterationRecord>> SharePublished(const LiveJob& job, int64_t from,
                                                                   int64_t to) {
  std::vector<std::shared_ptr<const IterationRecord>> shared;
  if (from < job.ring_first) return shared;
  const int64_t end = std::min(to, job.published);
  if (end > from) shared.reserve(static_cast<size_t>(end - from));
  for (int64_t i = from; i < end; ++i) shared.push_back(job.ring[i - job.ring_first]);
  return shared;
}

void AppendRecords(const std::vector<std::shared_ptr<const IterationRecord>>& shared,
                   RecordFields fields, std::vector<IterationRecord>* records) {
  records->reserve(records->size() + shared.size());
  for (const std::shared_ptr<const IterationRecord>& record : shared) {
    records->push_back(fields == RecordFields::kScalars ? WithoutVectors(*record) : *record);
  }
}

}  // namespace rpgpe
