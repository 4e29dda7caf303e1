#include "server/worker_client.h"

#include "absl/strings/str_cat.h"

namespace rpgpe {
namespace {

class ChannelPendingChunk : public PendingChunk {
 public:
  ChannelPendingChunk(std::shared_ptr<WorkerChannel> channel, uint64_t chunk_id)
      : channel_(std::move(channel)), chunk_id_(chunk_id) {}
  void Cancel() override { channel_->CancelChunk(chunk_id_); }

 private:
  const std::shared_ptr<WorkerChannel> channel_;
  const uint64_t chunk_id_;
};

class NoPendingChunk : public PendingChunk {
 public:
  void Cancel() override {}
};

}  // namespace

std::unique_ptr<PendingChunk> ChannelWorkerClient::Send(const WorkerEntry& worker,
                                                        const std::string& job_id,
                                                        const RolloutBatch& chunk,
                                                        int64_t timeout_ms, ChunkDone done) {
  if (!worker.channel) {
    done(absl::UnavailableError(absl::StrCat("worker ", worker.id, " has no session")));
    return std::make_unique<NoPendingChunk>();
  }
  const uint64_t chunk_id = worker.channel->SendChunk(job_id, chunk, timeout_ms, std::move(done));
  return std::make_unique<ChannelPendingChunk>(worker.channel, chunk_id);
}

}  // namespace rpgpe
