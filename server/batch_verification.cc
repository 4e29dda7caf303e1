// BatchEvaluation's verification: which workers may check an answer
// (AvoidFor), when answers agree enough to be accepted (AcceptAgreement),
// and what a verified chunk no worker is left for does (ResolveUnverified).
// The rules are docs/reliability.md's "Answers: probation, verification and
// majorities".
#include <spdlog/spdlog.h>

#include <algorithm>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "server/batch_evaluation.h"

namespace rpgpe {

bool BatchEvaluation::OtherHostCouldVerify(const Chunk& chunk, const std::string& host) const {
  if (host.empty()) return false;
  // A worker that reported an error for this chunk (or missed its
  // deadline) had its chance: it is not one to wait for.
  std::set<std::string> reporters;
  for (const Failure& f : chunk.failures) reporters.insert(f.worker_id);
  return context_.slots->OtherHostOffers(host, options_.environment, reporters);
}

bool BatchEvaluation::AcceptAgreement(int chunk_index, bool* only_one_host) {
  Chunk& chunk = chunks_[chunk_index];
  if (only_one_host != nullptr) *only_one_host = false;
  const std::vector<Answer>& answers = chunk.answers;
  // Whether two answers of `host`, one of them from an identity on
  // probation, may verify each other, asked once per host: new identities
  // of one machine (a worker that renames itself, say) are one machine's
  // word, not a verification while a worker of another machine could give
  // one (now, or once back from a restart, a cut link or a short
  // quarantine), nor ever once another machine's answer contradicted them.
  // On one machine (every worker on loopback) they are all there is. Two
  // identities in good standing of one host verify each other as any two
  // (were they to collude, nothing could tell: docs/reliability.md).
  std::vector<std::pair<std::string, bool>> other_host_could;  // OtherHostCouldVerify, by host
  auto allowed = [&](const std::string& host) {
    if (chunk.contradicted_hosts.count(host) > 0) return false;
    for (const auto& [h, could] : other_host_could) {
      if (h == host) return !could;
    }
    const bool could = OtherHostCouldVerify(chunk, host);
    other_host_could.emplace_back(host, could);
    return !could;
  };
  // An answer of another host than `host` that differs from `results`.
  auto contradicted = [&](const std::string& host, const std::vector<RolloutResult>& results) {
    return std::any_of(answers.begin(), answers.end(), [&](const Answer& a) {
      return !a.host.empty() && a.host != host && !SameResults(a.results, results);
    });
  };
  // The newest answer first (the one that just came), each with every
  // earlier one: the first pair of distinct workers that agree and count.
  for (size_t j = answers.size(); j-- > 1;) {
    for (size_t i = 0; i < j; ++i) {
      const Answer& first = answers[i];
      const Answer& latest = answers[j];
      if (first.worker_id == latest.worker_id || !SameResults(first.results, latest.results)) {
        continue;
      }
      if (!latest.host.empty() && first.host == latest.host &&
          (first.on_probation || latest.on_probation)) {
        if (contradicted(latest.host, latest.results)) {
          chunk.contradicted_hosts.insert(latest.host);
        }
        if (!allowed(latest.host)) {
          chunk.one_host = latest.host;
          // What the newest answer did (a later one that disagrees with
          // everything is a mismatch, as ever).
          if (only_one_host != nullptr && j + 1 == answers.size()) *only_one_host = true;
          continue;
        }
      }
      // Two distinct workers agree: those that answered otherwise are in
      // the minority (an answer that agrees with theirs is not).
      for (const Answer& a : answers) {
        if (a.worker_id == first.worker_id || a.worker_id == latest.worker_id ||
            SameResults(a.results, latest.results)) {
          continue;
        }
        context_.slots->Quarantine(
            a.worker_id,
            absl::StrCat("answered samples [", chunk.begin, ", ", chunk.end, ") of iteration ",
                         batch_.iteration, " of job ", job_id_, " differently from workers ",
                         first.worker_id, " and ", latest.worker_id));
      }
      const Answer accepted = latest;
      const std::string verifier = first.worker_id;
      Accept(chunk_index, accepted, {verifier, accepted.worker_id});
      context_.slots->Verified(verifier, accepted.worker_id);
      context_.slots->Verified(accepted.worker_id, verifier);
      return true;
    }
  }
  return false;
}

std::set<std::string> BatchEvaluation::AvoidFor(const Chunk& chunk) const {
  std::set<std::string> avoid = chunk.tried;
  // A verifier (or a decider) in good standing when one can run it: a new
  // identity (a renamed liar, say) should not be the one to check another.
  if (!chunk.verify || chunk.answers.empty()) return avoid;
  std::vector<std::string> probationers;
  bool standing_eligible = false;
  const std::shared_ptr<const std::vector<WorkerEntry>> eligible =
      context_.slots->Eligible(options_.environment);
  for (const WorkerEntry& w : *eligible) {
    if (context_.slots->OnProbation(w.id)) {
      probationers.push_back(w.id);
    } else if (avoid.count(w.id) == 0) {
      standing_eligible = true;
    }
  }
  if (standing_eligible) avoid.insert(probationers.begin(), probationers.end());
  // And from another host than the answers so far when one can run it: a
  // worker that renames itself (a new identity each time, all on probation
  // just after a coordinator restart) must not verify its own answers. On
  // one machine (every worker on loopback) this avoids nobody.
  std::set<std::string> answer_hosts;
  for (const Answer& a : chunk.answers) {
    if (!a.host.empty()) answer_hosts.insert(a.host);
  }
  if (answer_hosts.empty()) return avoid;
  std::vector<std::string> same_host;
  bool other_host_eligible = false;
  for (const WorkerEntry& w : *eligible) {
    if (avoid.count(w.id) > 0) continue;
    if (answer_hosts.count(PeerHost(w.address)) > 0) {
      same_host.push_back(w.id);
    } else {
      other_host_eligible = true;
    }
  }
  if (other_host_eligible) avoid.insert(same_host.begin(), same_host.end());
  return avoid;
}

bool BatchEvaluation::ResolveUnverified(int chunk_index, int64_t now) {
  Chunk& chunk = chunks_[chunk_index];
  // Workers of one host agreed while another host could verify: that may
  // have changed (the other host forgotten, caught lying, or failed it).
  if (!chunk.one_host.empty() && AcceptAgreement(chunk_index, nullptr)) return true;
  if (chunk.answers.size() == 1 && chunk.probation &&
      !OtherHostCouldVerify(chunk, chunk.answers[0].host)) {
    // Verified only for the probation, and every other worker has tried
    // it (or left, and no worker of another host could verify it soon):
    // nothing can check it now. (While one could, the renamer's next name
    // must not get its lie accepted alone: it waits as any verified chunk.)
    spdlog::info(
        "job {}: samples [{}, {}) of iteration {}: no other worker could verify the answer of "
        "worker {} (on probation); accepting it",
        job_id_, chunk.begin, chunk.end, batch_.iteration, chunk.answers[0].worker_id);
    const Answer only = chunk.answers[0];
    Accept(chunk_index, only, {only.worker_id});
    return true;
  }
  if (chunk.answers.size() == 1) {
    if (options_.accept_unverified_after_ms >= 0 &&
        now - chunk.stuck_since_ms >= options_.accept_unverified_after_ms) {
      spdlog::warn(
          "job {}: samples [{}, {}) of iteration {} cannot be verified: no second worker came "
          "within {} ms; accepting the answer of worker {}",
          job_id_, chunk.begin, chunk.end, batch_.iteration, options_.accept_unverified_after_ms,
          chunk.answers[0].worker_id);
      const Answer only = chunk.answers[0];
      Accept(chunk_index, only, {only.worker_id});
      return true;
    }
    // Otherwise never accepted on one worker's word: wait for a second
    // worker (another joins, or a quarantine ends).
    if (!chunk.waiting_logged) {
      chunk.waiting_logged = true;
      spdlog::warn(
          "job {}: samples [{}, {}) of iteration {} wait for a second worker to verify the "
          "answer of worker {}",
          job_id_, chunk.begin, chunk.end, batch_.iteration, chunk.answers[0].worker_id);
    }
    return false;
  }
  std::vector<std::string> workers;
  for (const Answer& a : chunk.answers) workers.push_back(a.worker_id);
  // Two that disagree, and no third worker to decide: wait a while for one
  // (the cluster may be in flux, e.g. just after a restart), then ask both
  // again, and fail only when they still disagree.
  if (now - chunk.stuck_since_ms < context_.options.lone_failure_wait_ms) return false;
  if (chunk.reruns == 0) {
    ++chunk.reruns;
    for (const Answer& a : chunk.answers) chunk.tried.erase(a.worker_id);
    chunk.answers.clear();
    chunk.one_host.clear();
    chunk.stuck_since_ms = -1;
    return true;
  }
  // They still disagree: without a majority nobody can tell the liar, and
  // one worker must not be able to fail a job. The batch is held until a
  // third worker comes (one joins, or a quarantine ends) to decide; the
  // minority is quarantined then (OnAnswer).
  if (!chunk.one_host.empty()) {
    Hold(chunk_index,
         absl::StrCat("waiting for a worker of another host to verify samples [", chunk.begin, ", ",
                      chunk.end, ") of iteration ", batch_.iteration, ": workers ",
                      absl::StrJoin(workers, " and "), " answered them, and only workers of host ",
                      chunk.one_host, " agree"));
    return false;
  }
  Hold(chunk_index, absl::StrCat("waiting for a third worker to decide: workers ",
                                 absl::StrJoin(workers, " and "), " answered samples [",
                                 chunk.begin, ", ", chunk.end, ") of iteration ", batch_.iteration,
                                 " differently, bit for bit, twice"));
  return false;
}

}  // namespace rpgpe
