// The workers' half of proto/convert.h: workers, environments and chunks
// (job specs, records and jobs are in convert.cc).
#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/names.h"
#include "proto/convert.h"

namespace rpgpe {

// ---------------------------------------------------------------- workers

v1::WorkerInfo WorkerInfoToProto(const WorkerInfo& w) {
  v1::WorkerInfo p;
  p.set_worker_id(w.id);
  p.set_address(w.address);
  p.set_threads(w.threads);
  p.set_name(w.name);
  p.set_last_heartbeat_unix_ms(w.last_heartbeat_unix_ms);
  p.set_chunks_done(w.chunks_done);
  p.set_chunks_failed(w.chunks_failed);
  p.set_rollouts_done(w.rollouts_done);
  p.set_version(w.version);
  p.set_identity(w.identity);
  p.set_quarantined(w.quarantined);
  p.set_quarantine_reason(w.quarantine_reason);
  p.set_quarantined_until_unix_ms(w.quarantined_until_unix_ms);
  p.set_consecutive_failures(w.consecutive_failures);
  p.set_probation_remaining(w.probation_remaining);
  for (const std::string& e : w.environments) p.add_environments(e);
  return p;
}

WorkerInfo WorkerInfoFromProto(const v1::WorkerInfo& p) {
  WorkerInfo w;
  w.id = p.worker_id();
  w.address = p.address();
  w.threads = p.threads();
  w.name = p.name();
  w.last_heartbeat_unix_ms = p.last_heartbeat_unix_ms();
  w.chunks_done = p.chunks_done();
  w.chunks_failed = p.chunks_failed();
  w.rollouts_done = p.rollouts_done();
  w.version = p.version();
  w.identity = p.identity();
  w.quarantined = p.quarantined();
  w.quarantine_reason = p.quarantine_reason();
  w.quarantined_until_unix_ms = p.quarantined_until_unix_ms();
  w.consecutive_failures = p.consecutive_failures();
  w.probation_remaining = p.probation_remaining();
  w.environments.assign(p.environments().begin(), p.environments().end());
  return w;
}

v1::QuarantineInfo QuarantineInfoToProto(const QuarantineInfo& q) {
  v1::QuarantineInfo p;
  p.set_identity(q.identity);
  p.set_reason(q.reason);
  p.set_until_unix_ms(q.until_unix_ms);
  return p;
}

QuarantineInfo QuarantineInfoFromProto(const v1::QuarantineInfo& p) {
  return QuarantineInfo{p.identity(), p.reason(), p.until_unix_ms()};
}

v1::EnvironmentDescriptor EnvironmentInfoToProto(const EnvironmentInfo& e) {
  v1::EnvironmentDescriptor p;
  p.set_name(e.name);
  p.set_version(e.version);
  p.set_description(e.description);
  for (const EnvParam& param : e.params) {
    v1::EnvironmentParameter* q = p.add_params();
    q->set_name(param.name);
    q->set_default_value(param.default_value);
    q->set_min(param.min);
    q->set_max(param.max);
    q->set_min_exclusive(param.min_exclusive);
    q->set_max_exclusive(param.max_exclusive);
    q->set_doc(param.doc);
  }
  p.set_state_dim(e.state_dim);
  p.set_action_dim(e.action_dim);
  p.set_default_horizon(e.defaults.horizon);
  p.set_default_discount(e.defaults.discount);
  p.set_default_features(e.defaults.features);
  p.set_default_bias(e.defaults.bias);
  for (const std::vector<double>& grid : e.defaults.default_rbf_centers) {
    p.add_default_rbf_centers()->mutable_values()->Add(grid.begin(), grid.end());
  }
  p.mutable_observation_low()->Add(e.observation_low.begin(), e.observation_low.end());
  p.mutable_observation_high()->Add(e.observation_high.begin(), e.observation_high.end());
  p.set_fingerprint(e.fingerprint);
  // An infinite bound is no bound: left unset (what a reader without these
  // fields sees too).
  if (std::isfinite(e.reward_min)) p.set_reward_min(e.reward_min);
  if (std::isfinite(e.reward_max)) p.set_reward_max(e.reward_max);
  p.set_digest(e.digest);
  p.mutable_action_low()->Add(e.action_low.begin(), e.action_low.end());
  p.mutable_action_high()->Add(e.action_high.begin(), e.action_high.end());
  p.set_discrete_actions(e.discrete_actions);
  return p;
}

EnvironmentInfo EnvironmentInfoFromProto(const v1::EnvironmentDescriptor& p) {
  EnvironmentInfo e;
  e.name = p.name();
  e.version = p.version();
  e.description = p.description();
  for (const v1::EnvironmentParameter& q : p.params()) {
    e.params.push_back({.name = q.name(),
                        .default_value = q.default_value(),
                        .min = q.min(),
                        .max = q.max(),
                        .min_exclusive = q.min_exclusive(),
                        .max_exclusive = q.max_exclusive(),
                        .doc = q.doc()});
  }
  e.state_dim = p.state_dim();
  e.action_dim = p.action_dim();
  e.defaults.horizon = p.default_horizon();
  e.defaults.discount = p.default_discount();
  e.defaults.features = p.default_features();
  e.defaults.bias = p.default_bias();
  for (const v1::DoubleList& grid : p.default_rbf_centers()) {
    e.defaults.default_rbf_centers.emplace_back(grid.values().begin(), grid.values().end());
  }
  e.observation_low.assign(p.observation_low().begin(), p.observation_low().end());
  e.observation_high.assign(p.observation_high().begin(), p.observation_high().end());
  e.fingerprint = p.fingerprint();
  // Unset: the defaults' infinities. A set value is kept as sent (even an
  // infinity or NaN) for ValidateEnvironmentInfo to judge.
  if (p.has_reward_min()) e.reward_min = p.reward_min();
  if (p.has_reward_max()) e.reward_max = p.reward_max();
  e.digest = p.digest();
  e.action_low.assign(p.action_low().begin(), p.action_low().end());
  e.action_high.assign(p.action_high().begin(), p.action_high().end());
  e.discrete_actions = p.discrete_actions();
  return e;
}

v1::EnvironmentOffer EnvironmentOfferToProto(const EnvironmentOffer& o) {
  v1::EnvironmentOffer p;
  *p.mutable_environment() = EnvironmentInfoToProto(o.descriptor);
  for (const std::string& id : o.worker_ids) p.add_worker_ids(id);
  for (const std::string& name : o.worker_names) p.add_worker_names(name);
  for (const std::string& identity : o.identities) p.add_identities(identity);
  p.set_identities_in_good_standing(o.identities_in_good_standing);
  return p;
}

EnvironmentOffer EnvironmentOfferFromProto(const v1::EnvironmentOffer& p) {
  EnvironmentOffer o;
  o.descriptor = EnvironmentInfoFromProto(p.environment());
  o.worker_ids.assign(p.worker_ids().begin(), p.worker_ids().end());
  o.worker_names.assign(p.worker_names().begin(), p.worker_names().end());
  o.identities.assign(p.identities().begin(), p.identities().end());
  o.identities_in_good_standing = p.identities_in_good_standing();
  return o;
}

v1::WorkerHello WorkerHelloToProto(const WorkerHello& h) {
  v1::WorkerHello p;
  p.set_name(h.name);
  p.set_threads(h.threads);
  p.set_version(h.version);
  for (const EnvironmentInfo& e : h.environments) *p.add_environments() = EnvironmentInfoToProto(e);
  return p;
}

WorkerHello WorkerHelloFromProto(const v1::WorkerHello& p) {
  WorkerHello h{p.name(), p.threads(), p.version(), {}};
  for (const v1::EnvironmentDescriptor& e : p.environments()) {
    h.environments.push_back(EnvironmentInfoFromProto(e));
  }
  return h;
}

v1::ChunkBinding ChunkBindingToProto(const ChunkBinding& b) {
  v1::ChunkBinding p;
  p.set_job_id(b.job_id);
  p.set_iteration(b.iteration);
  p.set_begin(b.begin);
  p.set_end(b.end);
  p.set_kind(b.kind == SampleKind::kTest ? v1::SAMPLE_KIND_TEST : v1::SAMPLE_KIND_TRAIN);
  return p;
}

absl::StatusOr<ChunkBinding> ChunkBindingFromProto(const v1::ChunkBinding& p) {
  ChunkBinding b;
  b.job_id = p.job_id();
  b.iteration = p.iteration();
  b.begin = p.begin();
  b.end = p.end();
  switch (p.kind()) {
    case v1::SAMPLE_KIND_TRAIN:
      b.kind = SampleKind::kTrain;
      break;
    case v1::SAMPLE_KIND_TEST:
      b.kind = SampleKind::kTest;
      break;
    default:
      return absl::InvalidArgumentError(absl::StrCat(
          "kind: must be SAMPLE_KIND_TRAIN or SAMPLE_KIND_TEST, got ", static_cast<int>(p.kind())));
  }
  return b;
}

v1::ChunkRequest ChunkRequestToProto(uint64_t chunk_id, const std::string& job_id,
                                     const RolloutBatch& chunk) {
  v1::ChunkRequest p;
  p.set_chunk_id(chunk_id);
  *p.mutable_binding() = ChunkBindingToProto(
      ChunkBinding{job_id, chunk.iteration, chunk.begin, chunk.end, chunk.kind});
  *p.mutable_problem() = RolloutProblemToProto(*chunk.problem);
  FromVector(chunk.dist->eta, p.mutable_eta());
  FromVector(chunk.dist->tau, p.mutable_tau());
  p.set_sampling(SamplingName(chunk.sampling));
  if (chunk.normalizer != nullptr) {
    FromVector(chunk.normalizer->mean(), p.mutable_obs_mean());
    FromVector(chunk.normalizer->std(), p.mutable_obs_std());
  }
  return p;
}

absl::StatusOr<OwnedRolloutBatch> ChunkRequestFromProto(const v1::ChunkRequest& p) {
  if (!p.has_problem()) return absl::InvalidArgumentError("problem: required");
  if (!p.has_binding()) return absl::InvalidArgumentError("binding: required");
  absl::StatusOr<ChunkBinding> binding = ChunkBindingFromProto(p.binding());
  if (!binding.ok()) return binding.status();
  OwnedRolloutBatch batch;
  absl::StatusOr<RolloutProblem> problem = RolloutProblemFromProto(p.problem());
  if (!problem.ok()) return problem.status();
  batch.problem = *std::move(problem);
  if (p.obs_mean_size() > 0 || p.obs_std_size() > 0) {
    absl::StatusOr<ObservationNormalizer> normalizer =
        ObservationNormalizer::FromMoments(ToVector(p.obs_mean()), ToVector(p.obs_std()));
    if (!normalizer.ok()) return normalizer.status();
    batch.normalizer = *std::move(normalizer);
  }
  batch.dist.eta = ToVector(p.eta());
  batch.dist.tau = ToVector(p.tau());
  absl::StatusOr<Sampling> sampling = ParseSampling(p.sampling());
  if (!sampling.ok()) return sampling.status();
  batch.sampling = *sampling;
  batch.kind = binding->kind;
  batch.iteration = binding->iteration;
  batch.begin = binding->begin;
  batch.end = binding->end;
  batch.job_id = binding->job_id;
  return batch;
}

v1::ChunkResult ChunkResultToProto(const ChunkAnswer& a) {
  v1::ChunkResult p;
  p.set_chunk_id(a.chunk_id);
  *p.mutable_binding() = ChunkBindingToProto(a.binding);
  p.set_worker_micros(a.worker_micros);
  if (a.results.ok()) {
    p.mutable_results()->Reserve(static_cast<int>(a.results->size()));
    for (const RolloutResult& r : *a.results) {
      v1::SampleResult* out = p.add_results();
      out->set_ret(r.ret);
      out->set_steps(r.steps);
      if (r.obs.count > 0) *out->mutable_obs() = ObservationSumsToProto(r.obs);
    }
  } else {
    p.set_error_code(static_cast<int>(a.results.status().code()));
    p.set_error_message(std::string(a.results.status().message()));
  }
  return p;
}

absl::StatusOr<ChunkAnswer> ChunkResultFromProto(const v1::ChunkResult& p) {
  ChunkAnswer a;
  a.chunk_id = p.chunk_id();
  absl::StatusOr<ChunkBinding> binding = ChunkBindingFromProto(p.binding());
  if (!binding.ok()) return binding.status();
  a.binding = *binding;
  if (p.worker_micros() < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("worker_micros: must be >= 0, got ", p.worker_micros()));
  }
  a.worker_micros = p.worker_micros();
  if (p.error_code() == 0) {
    std::vector<RolloutResult> results;
    results.reserve(p.results_size());
    for (int i = 0; i < p.results_size(); ++i) {
      const v1::SampleResult& r = p.results(i);
      absl::StatusOr<ObservationSums> obs =
          ObservationSumsFromProto(r.obs(), absl::StrCat("results[", i, "].obs"));
      if (!obs.ok()) return obs.status();
      results.push_back({r.ret(), r.steps(), *std::move(obs)});
    }
    a.results = std::move(results);
  } else {
    if (p.error_code() < 1 || p.error_code() > 16) {
      return absl::InvalidArgumentError(
          absl::StrCat("error_code: must be a canonical status code, got ", p.error_code()));
    }
    a.results = absl::Status(static_cast<absl::StatusCode>(p.error_code()), p.error_message());
  }
  return a;
}

}  // namespace rpgpe
