#include "worker/plugin_protocol.h"

#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>

namespace rpgpe::plugin_protocol {
namespace {

using Clock = std::chrono::steady_clock;

bool SendAll(int fd, const char* data, size_t size) {
  while (size > 0) {
    const ssize_t n = ::send(fd, data, size, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    data += n;
    size -= static_cast<size_t>(n);
  }
  return true;
}

// Reads all of `size` bytes: kFrame, kEnd (end of stream or an error), or
// kTimeout once `deadline` passes (Clock::time_point::max(): never).
ReadOutcome ReadAll(int fd, char* data, size_t size, Clock::time_point deadline) {
  while (size > 0) {
    if (deadline != Clock::time_point::max()) {
      const auto left =
          std::chrono::ceil<std::chrono::milliseconds>(deadline - Clock::now()).count();
      pollfd p{fd, POLLIN, 0};
      const int ready = ::poll(&p, 1, static_cast<int>(std::max<int64_t>(0, left)));
      if (ready < 0 && errno == EINTR) continue;
      if (ready == 0) return ReadOutcome::kTimeout;
    }
    const ssize_t n = ::read(fd, data, size);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return ReadOutcome::kEnd;
    data += n;
    size -= static_cast<size_t>(n);
  }
  return ReadOutcome::kFrame;
}

uint64_t Decode(const char* bytes, int count) {
  uint64_t v = 0;
  for (int b = 0; b < count; ++b) {
    v |= static_cast<uint64_t>(static_cast<uint8_t>(bytes[b])) << (8 * b);
  }
  return v;
}

std::string Encode(uint64_t v, int count) {
  std::string out(count, '\0');
  for (int b = 0; b < count; ++b) out[b] = static_cast<char>((v >> (8 * b)) & 0xffu);
  return out;
}

}  // namespace

bool WriteFrame(int fd, char type, const std::string& payload) {
  std::string frame = Encode(payload.size(), 4);
  frame += type;
  frame += payload;
  return SendAll(fd, frame.data(), frame.size());
}

ReadOutcome ReadFrameBefore(int fd, Clock::time_point deadline, char* type, std::string* payload) {
  char header[5];
  if (ReadOutcome r = ReadAll(fd, header, sizeof header, deadline); r != ReadOutcome::kFrame) {
    return r;
  }
  const uint64_t size = Decode(header, 4);
  if (size > kMaxFrame) return ReadOutcome::kEnd;
  *type = header[4];
  payload->resize(size);
  if (size == 0) return ReadOutcome::kFrame;
  return ReadAll(fd, payload->data(), size, deadline);
}

bool ReadFrame(int fd, char* type, std::string* payload) {
  return ReadFrameBefore(fd, Clock::time_point::max(), type, payload) == ReadOutcome::kFrame;
}

std::string EncodeIndex(int64_t index) { return Encode(static_cast<uint64_t>(index), 8); }

int64_t DecodeIndex(const std::string& payload) {
  return static_cast<int64_t>(
      Decode(payload.data(), static_cast<int>(std::min<size_t>(8, payload.size()))));
}

std::string EncodeStatus(const absl::Status& status) {
  return Encode(static_cast<uint32_t>(status.code()), 4) + std::string(status.message());
}

absl::Status DecodeStatus(const std::string& payload) {
  if (payload.size() < 4) return absl::InternalError("plugin host: a malformed error frame");
  const uint64_t raw = Decode(payload.data(), 4);
  const auto code = raw <= static_cast<uint64_t>(absl::StatusCode::kUnauthenticated)
                        ? static_cast<absl::StatusCode>(raw)
                        : absl::StatusCode::kUnknown;
  if (code == absl::StatusCode::kOk) {
    return absl::InternalError("plugin host: an error frame without an error");
  }
  return absl::Status(code, payload.substr(4));
}

}  // namespace rpgpe::plugin_protocol
