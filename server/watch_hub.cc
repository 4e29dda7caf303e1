#include "server/watch_hub.h"

#include <algorithm>
#include <memory>
#include <optional>
#include <utility>

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

// Records read from the store at a time by a watcher that is behind.
constexpr int64_t kWatchPage = 256;

}  // namespace

WatchHub::WatchHub(JobStore* store, FindLiveFn find_live, ReasonFn reason)
    : store_(store), find_live_(std::move(find_live)), reason_(std::move(reason)) {}

WatchHub::~WatchHub() { Stop(); }

absl::StatusOr<std::unique_ptr<WatchCursor>> WatchHub::Open(const std::string& id, WatchStart start,
                                                            std::function<void()> wake) {
  if (shutting_down()) return absl::UnavailableError("coordinator is shutting down");
  std::unique_ptr<WatchCursor> cursor(new WatchCursor());
  cursor->hub_ = this;
  cursor->id_ = id;
  if (std::shared_ptr<LiveJob> job = find_live_(id); job != nullptr) {
    {
      absl::MutexLock lock(&job->mu);
      cursor->next_ = std::max<int64_t>(job->first_iteration, start.from_iteration);
      if (start.tail.has_value()) {
        cursor->next_ = std::max(cursor->next_, job->published - std::max<int64_t>(0, *start.tail));
      }
    }
    cursor->job_ = job;
    absl::MutexLock lock(&mu_);
    watchers_[job.get()].push_back(Registration{cursor.get(), std::move(wake)});
    return cursor;
  }
  absl::StatusOr<StoredJob> stored = store_->GetJob(id);
  if (!stored.ok()) return stored.status();
  cursor->next_ = std::max<int64_t>(stored->first_iteration, start.from_iteration);
  if (start.tail.has_value()) {
    cursor->next_ =
        std::max(cursor->next_, stored->iterations_done - std::max<int64_t>(0, *start.tail));
  }
  cursor->stored_ = *std::move(stored);
  return cursor;
}

absl::Status WatchHub::Watch(const std::string& id, int64_t from_iteration,
                             const std::function<bool(const JobEvent&)>& emit,
                             const std::function<bool()>& stop) {
  // A wake counter the blocking watcher waits on.
  struct Signal {
    absl::Mutex mu;
    int64_t count ABSL_GUARDED_BY(mu) = 0;
  };
  auto signal = std::make_shared<Signal>();
  WatchStart start;
  start.from_iteration = from_iteration;
  absl::StatusOr<std::unique_ptr<WatchCursor>> cursor = Open(id, start, [signal] {
    absl::MutexLock lock(&signal->mu);
    ++signal->count;
  });
  if (!cursor.ok()) return cursor.status();
  while (true) {
    int64_t seen;
    {
      absl::MutexLock lock(&signal->mu);
      seen = signal->count;
    }
    absl::StatusOr<WatchCursor::Step> step = (*cursor)->Next();
    if (!step.ok()) return step.status();
    if (step->kind == WatchCursor::Kind::kDone) return absl::OkStatus();
    if (step->kind == WatchCursor::Kind::kEvent) {
      if (!emit(step->event)) return absl::CancelledError("watcher went away");
      continue;
    }
    if (stop && stop()) return absl::CancelledError("watch stopped");
    absl::MutexLock lock(&signal->mu);
    auto woken = [&signal, seen]()
                     ABSL_EXCLUSIVE_LOCKS_REQUIRED(signal->mu) { return signal->count != seen; };
    signal->mu.AwaitWithTimeout(absl::Condition(&woken), absl::Milliseconds(250));
  }
}

void WatchHub::Unregister(WatchCursor* cursor) {
  if (cursor->job_ == nullptr) return;
  absl::MutexLock lock(&mu_);
  auto it = watchers_.find(cursor->job_.get());
  if (it == watchers_.end()) return;
  std::vector<Registration>& list = it->second;
  list.erase(std::remove_if(list.begin(), list.end(),
                            [cursor](const Registration& r) { return r.cursor == cursor; }),
             list.end());
  if (list.empty()) watchers_.erase(it);
}

void WatchHub::Wake(const LiveJob& job) {
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    auto it = watchers_.find(&job);
    if (it == watchers_.end()) return;
    for (const Registration& r : it->second) wakes.push_back(r.wake);
  }
  Deliver(std::move(wakes));
}

void WatchHub::Deliver(std::vector<std::function<void()>> wakes) {
  if (wakes.empty()) return;
  {
    absl::MutexLock lock(&notify_mu_);
    if (notify_running_) {
      for (std::function<void()>& wake : wakes) notify_queue_.push_back(std::move(wake));
      return;
    }
  }
  for (const std::function<void()>& wake : wakes) wake();  // no notifier (not started or gone)
}

void WatchHub::Start() {
  absl::MutexLock lock(&notify_mu_);
  if (notify_running_ || notify_stop_) return;
  notify_running_ = true;
  notifier_ = std::thread([this] { NotifierLoop(); });
}

void WatchHub::BeginShutdown() {
  shutting_down_ = true;
  std::vector<std::function<void()>> wakes;
  {
    absl::MutexLock lock(&mu_);
    for (const auto& [job, list] : watchers_) {
      for (const Registration& r : list) wakes.push_back(r.wake);
    }
  }
  Deliver(std::move(wakes));
}

void WatchHub::Stop() {
  {
    absl::MutexLock lock(&notify_mu_);
    notify_stop_ = true;
  }
  if (notifier_.joinable()) notifier_.join();  // after delivering every wake
}

void WatchHub::NotifierLoop() {
  std::vector<std::function<void()>> batch;
  while (true) {
    {
      absl::MutexLock lock(&notify_mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(notify_mu_) {
        return notify_stop_ || !notify_queue_.empty();
      };
      notify_mu_.Await(absl::Condition(&ready));
      if (notify_queue_.empty()) {  // stopping, and everything was delivered
        notify_running_ = false;
        return;
      }
      batch.swap(notify_queue_);
    }
    for (const std::function<void()>& wake : batch) wake();
    batch.clear();
  }
}

WatchCursor::~WatchCursor() {
  if (hub_ != nullptr) hub_->Unregister(this);
}

absl::StatusOr<WatchCursor::Step> WatchCursor::Next() {
  if (hub_ == nullptr) return absl::InternalError("watch cursor not opened");
  return job_ != nullptr ? NextLive() : NextStored();
}

void WatchCursor::MarkJobSent(Step* step) {
  step->kind = Kind::kEvent;
  step->event.job.latest.reset();
  step->event.job_is_summary = sent_whole_job_;
  sent_whole_job_ = true;
}

void WatchCursor::SetJob(Step* step, const LiveJob& live, std::optional<LiveJobSnapshot>* whole) {
  if (sent_whole_job_) {
    step->event.job = ToJobSummary(live, hub_->reason_(live));
  } else {
    *whole = SnapshotOf(live, hub_->reason_(live));
  }
  MarkJobSent(step);
}

void WatchCursor::AssembleWhole(Step* step, const std::optional<LiveJobSnapshot>& whole) {
  if (!whole.has_value()) return;
  step->event.job = ToJob(*whole);
  step->event.job.latest.reset();
}

void WatchCursor::SetStoredJob(Step* step) {
  step->event.job = sent_whole_job_ ? ToJobSummary(*stored_) : ToJob(*stored_);
  MarkJobSent(step);
}

void WatchCursor::TakeBuffered(Step* step) {
  step->event.record = std::move(buffer_.front());
  buffer_.pop_front();
  next_ = step->event.record->iteration + 1;
}

WatchCursor::Step WatchCursor::FromLiveBuffer(const LiveJob& live, bool more,
                                              std::optional<LiveJobSnapshot>* whole) {
  Step step;
  TakeBuffered(&step);
  SetJob(&step, live, whole);
  step.more = more;
  return step;
}

WatchCursor::Step WatchCursor::FromStoredBuffer() {
  Step step;
  TakeBuffered(&step);
  SetStoredJob(&step);
  step.more = true;  // a record or the state follows
  return step;
}

absl::StatusOr<WatchCursor::Step> WatchCursor::NextStored() {
  const StoredJob& stored = *stored_;
  if (buffer_.empty() && next_ < stored.iterations_done) {
    absl::StatusOr<std::vector<IterationRecord>> records = hub_->store_->HistoryRange(
        id_, next_, std::min(stored.iterations_done, next_ + kWatchPage), RecordFields::kAll);
    if (!records.ok()) return records.status();
    if (records->empty()) {
      return absl::DataLossError(
          absl::StrCat("job ", id_, ": iteration ", next_, " is not in the store"));
    }
    for (IterationRecord& r : *records) buffer_.push_back(std::move(r));
  }
  if (!buffer_.empty()) return FromStoredBuffer();
  Step step;
  if (!final_sent_) {
    final_sent_ = true;
    step.kind = Kind::kEvent;
    step.event.state = stored.state;
    step.event.job = ToJob(stored);
    step.event.job.latest.reset();
    return step;
  }
  if (!IsFinal(stored.state)) {
    return absl::UnavailableError(absl::StrCat("job ", id_,
                                               " is not running on this coordinator (it is "
                                               "shutting down); watch it again after the restart"));
  }
  step.kind = Kind::kDone;
  return step;
}

absl::StatusOr<WatchCursor::Step> WatchCursor::NextLive() {
  LiveJob* job = job_.get();
  if (!buffer_.empty()) {
    Step step;
    std::optional<LiveJobSnapshot> whole;
    {
      absl::MutexLock lock(&job->mu);
      const bool more = buffer_.front().iteration + 1 < job->published;
      step = FromLiveBuffer(*job, more, &whole);
    }
    AssembleWhole(&step, whole);
    return step;
  }
  Step step;
  int64_t read_from = -1, read_to = -1;
  // Under the job's lock only pointer and small copies: the record is
  // shared (published records never change) and a whole job is a snapshot,
  // both copied or assembled after it (O(d) with vectors recorded).
  std::shared_ptr<const IterationRecord> record;
  std::optional<LiveJobSnapshot> whole;
  {
    absl::MutexLock lock(&job->mu);
    if (hub_->shutting_down()) return absl::UnavailableError("coordinator is shutting down");
    if (next_ < job->published) {
      if (next_ >= job->ring_first) {
        record = job->ring[next_ - job->ring_first];
        SetJob(&step, *job, &whole);
        ++next_;
        step.more = next_ < job->published;
      } else {
        // Older than the ring: committed, so in the store.
        read_from = next_;
        read_to = std::min(job->ring_first, next_ + kWatchPage);
      }
    } else if (job->state_version != seen_state_version_) {
      seen_state_version_ = job->state_version;
      sent_whole_job_ = true;
      step.kind = Kind::kEvent;
      step.event.state = job->state;
      whole = SnapshotOf(*job, hub_->reason_(*job));
    } else if (IsFinal(job->state)) {
      step.kind = Kind::kDone;
      return step;
    } else {
      return step;  // kNothingYet
    }
  }
  if (read_from < 0) {
    AssembleWhole(&step, whole);
    if (record != nullptr) step.event.record = *record;
    return step;
  }
  absl::StatusOr<std::vector<IterationRecord>> records =
      hub_->store_->HistoryRange(id_, read_from, read_to, RecordFields::kAll);
  if (!records.ok()) return records.status();
  if (records->empty() || records->front().iteration != read_from) {
    return absl::DataLossError(
        absl::StrCat("job ", id_, ": iteration ", read_from, " is published but not in the store"));
  }
  for (IterationRecord& r : *records) buffer_.push_back(std::move(r));
  return NextLive();
}

}  // namespace rpgpe
