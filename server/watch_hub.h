// Watchers of jobs: cursors over a job's records and state changes, and the
// thread that wakes them.
//
// Open() returns a cursor over one job; the hub calls the cursor's wake
// function when something new may be there (O(1) per watcher per change;
// the watcher pulls with Next()). Records a live job still holds in memory
// come from its ring (live_job.h); older ones, and those of jobs that are
// not live, are paged from the store's read connection.
//
// Who wakes: whoever changes a live job (publishes a record, or bumps its
// state_version) calls Wake(job) after releasing the job's `mu`. The wakes
// run on the hub's notifier thread, never on the caller's (a wake may
// encode and send an event).
//
// Thread safety: all methods may be called concurrently; one thread at a
// time per cursor. Lock order: the hub's locks are taken after a job's `mu`
// and call nothing with them held.
#ifndef RPGPE_SERVER_WATCH_HUB_H_
#define RPGPE_SERVER_WATCH_HUB_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/job_store.h"
#include "server/live_job.h"
#include "service/job.h"

namespace rpgpe {

class WatchHub;

// Where a watch starts: at `from_iteration`, or, with `tail` set, at the
// last `tail` published iterations (max of the two).
struct WatchStart {
  int64_t from_iteration = 0;
  std::optional<int64_t> tail;
};

// A watcher's cursor over one job. Next() returns the events in order: the
// records from the start on, one at a time, then a state event when the
// state (or the reason it waits) changed since the last one; the first
// state event comes once the records published at opening are returned.
// Destroying the cursor stops the wake calls; the hub must outlive it.
// Thread safety: one thread at a time per cursor.
class WatchCursor {
 public:
  enum class Kind { kEvent, kNothingYet, kDone };
  struct Step {
    Kind kind = Kind::kNothingYet;
    JobEvent event;     // for kEvent
    bool more = false;  // for kEvent: another event is ready right after this one
  };
  ~WatchCursor();
  // kEvent with the next event; kNothingYet when none is ready (wake is
  // called when one is); kDone once the job is final and every event was
  // returned. Unavailable when the hub shuts down; the store's error when
  // an older record cannot be read.
  absl::StatusOr<Step> Next();

 private:
  friend class WatchHub;
  WatchCursor() = default;
  // Returns the first buffered record as an event with the job, whole or its
  // summary (SetJob): the live job's (a whole one left in *whole, for
  // AssembleWhole after the lock), or stored_'s.
  Step FromLiveBuffer(const LiveJob& live, bool more, std::optional<LiveJobSnapshot>* whole)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);
  Step FromStoredBuffer();
  // Moves the first buffered record into `step`.
  void TakeBuffered(Step* step);
  // The event of a record, with the whole job for the stream's first event
  // and its summary after it (JobEvent::job_is_summary). The summary is set
  // here; the whole job is a snapshot in *whole, assembled (O(d)) by
  // AssembleWhole once the job's lock is released.
  void SetJob(Step* step, const LiveJob& live, std::optional<LiveJobSnapshot>* whole)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(live.mu);
  static void AssembleWhole(Step* step, const std::optional<LiveJobSnapshot>& whole);
  void SetStoredJob(Step* step);
  // What SetJob and SetStoredJob share once the job is set.
  void MarkJobSent(Step* step);
  absl::StatusOr<Step> NextLive();
  absl::StatusOr<Step> NextStored();

  WatchHub* hub_ = nullptr;
  std::shared_ptr<LiveJob> job_;  // null for a job that is not live (stored_)
  std::string id_;
  int64_t next_ = 0;  // the next record to return
  int64_t seen_state_version_ = -1;
  bool final_sent_ = false;
  bool sent_whole_job_ = false;         // later record events carry a summary
  std::optional<StoredJob> stored_;     // for a job that is not live: its stored form
  std::deque<IterationRecord> buffer_;  // records read ahead from the store
};

class WatchHub {
 public:
  // The live job with an id, or null.
  using FindLiveFn = std::function<std::shared_ptr<LiveJob>(const std::string& id)>;
  // Why a live job is where it is (Job::reason, for ToJob and
  // ToJobSummary); called with job.mu held.
  using ReasonFn = std::function<std::string(const LiveJob& job)>;

  // `store` must outlive the hub and the hub every cursor.
  WatchHub(JobStore* store, FindLiveFn find_live, ReasonFn reason);
  ~WatchHub();  // Stop()

  // A cursor over job `id` from `start`; `wake` is called (on the notifier
  // thread, with no lock held) whenever a new event may be ready. `wake`
  // must be cheap and must not destroy the cursor. NotFound for an
  // unknown id; Unavailable once shutting down.
  absl::StatusOr<std::unique_ptr<WatchCursor>> Open(const std::string& id, WatchStart start,
                                                    std::function<void()> wake);

  // Blocking form of Open: emits every event until the job is final (OK),
  // `emit` returns false or `stop()` is true (Cancelled; checked at least
  // every 250 ms), or the hub shuts down (Unavailable).
  absl::Status Watch(const std::string& id, int64_t from_iteration,
                     const std::function<bool(const JobEvent&)>& emit,
                     const std::function<bool()>& stop);

  // Wakes every cursor on `job` (call after changing it, with its mu
  // released).
  void Wake(const LiveJob& job);

  // Starts the notifier thread (before it, wakes run on the caller's
  // thread). Idempotent.
  void Start();
  // From now on Open and every cursor's Next are Unavailable; wakes every
  // cursor so that it learns it.
  void BeginShutdown();
  // Delivers the wakes queued so far and stops the notifier. Idempotent.
  void Stop();

 private:
  friend class WatchCursor;
  struct Registration {
    WatchCursor* cursor;
    std::function<void()> wake;
  };
  void Unregister(WatchCursor* cursor);
  void Deliver(std::vector<std::function<void()>> wakes);
  void NotifierLoop();
  bool shutting_down() const { return shutting_down_.load(); }

  JobStore* const store_;
  const FindLiveFn find_live_;
  const ReasonFn reason_;
  std::atomic<bool> shutting_down_{false};

  absl::Mutex mu_;  // after a job's mu
  std::map<const LiveJob*, std::vector<Registration>> watchers_ ABSL_GUARDED_BY(mu_);

  absl::Mutex notify_mu_;
  std::vector<std::function<void()>> notify_queue_ ABSL_GUARDED_BY(notify_mu_);
  bool notify_running_ ABSL_GUARDED_BY(notify_mu_) = false;
  bool notify_stop_ ABSL_GUARDED_BY(notify_mu_) = false;
  std::thread notifier_;
};

}  // namespace rpgpe

#endif  // RPGPE_SERVER_WATCH_HUB_H_
