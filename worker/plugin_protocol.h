// The wire between rpgpe-worker and its plugin hosts (worker/plugin_sandbox.h):
// frames on one AF_UNIX stream socket, the host's fd 3. A frame is a 4-byte
// little-endian payload length, a 1-byte type and the payload.
//
// A serving host (rpgpe-worker --plugin-host --plugin P):
//   worker -> host  'C'  v1::ChunkRequest (the sub-chunk [lo, hi) to run)
//   host -> worker  'S'  EncodeIndex(i): sample i starts now
//   host -> worker  'R'  v1::ChunkResult (the sub-chunk's results or error)
// A describing host (--plugin-host --describe --plugin P), host -> worker
// only, in this order, then it exits:
//   'H'  text: how the host is contained and its memory limited
//   'A'  v1::EnvironmentDescriptor: P loaded (the descriptor, no fingerprint)
//   'D'  text: the fingerprint of the environment's probe rollouts
// where an 'E' frame (EncodeStatus: the error) may take the place of 'A'
// (LoadEnvironmentPlugin's error) or of 'D' (the probe rollouts' error).
//
// Thread safety: functions of one fd from one thread at a time.
#ifndef RPGPE_WORKER_PLUGIN_PROTOCOL_H_
#define RPGPE_WORKER_PLUGIN_PROTOCOL_H_

#include <chrono>
#include <cstdint>
#include <string>

#include "absl/status/status.h"

namespace rpgpe::plugin_protocol {

inline constexpr int kHostFd = 3;
inline constexpr uint32_t kMaxFrame = 256u << 20;

inline constexpr char kChunk = 'C', kStarted = 'S', kResult = 'R';
inline constexpr char kHello = 'H', kLoaded = 'A', kFingerprint = 'D', kError = 'E';

// Writes the frame; false when the peer is gone (never SIGPIPE).
bool WriteFrame(int fd, char type, const std::string& payload);

// Blocks for the next frame; false on end of stream, a short read or a
// payload over kMaxFrame.
bool ReadFrame(int fd, char* type, std::string* payload);

enum class ReadOutcome { kFrame, kEnd, kTimeout };
// ReadFrame, giving up (kTimeout) once `deadline` passes, also in the
// middle of a frame (the rest of the stream is then unusable). kEnd as
// ReadFrame's false.
ReadOutcome ReadFrameBefore(int fd, std::chrono::steady_clock::time_point deadline, char* type,
                            std::string* payload);

std::string EncodeIndex(int64_t index);
int64_t DecodeIndex(const std::string& payload);

// A status as an 'E' payload: its code (4 bytes, little-endian), its message.
std::string EncodeStatus(const absl::Status& status);
// The inverse; Internal for a payload shorter than 4 bytes or an OK code.
absl::Status DecodeStatus(const std::string& payload);

}  // namespace rpgpe::plugin_protocol

#endif  // RPGPE_WORKER_PLUGIN_PROTOCOL_H_
