#include "worker/plugin_output.h"

#include <fcntl.h>
#include <poll.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/text.h"

namespace rpgpe {
namespace {

using Clock = std::chrono::steady_clock;

constexpr size_t kReadBytes = 64 << 10;
// Per pipe and turn of the loop, so that one flooding host cannot starve
// the others' pipes (nor a retiring one keep Retire waiting for ever).
constexpr size_t kTurnBytes = 1 << 20;
constexpr size_t kRetireBytes = 16 << 20;

}  // namespace

PluginOutputLog::PluginOutputLog(PluginOutputOptions options) : options_(std::move(options)) {
  if (::pipe2(wake_, O_CLOEXEC | O_NONBLOCK) != 0) {
    spdlog::error("plugin output: cannot create a pipe: {}", std::strerror(errno));
  }
  {
    absl::MutexLock lock(&mu_);
    buffer_.resize(kReadBytes);
  }
  thread_ = std::thread([this] { Run(); });
}

PluginOutputLog::~PluginOutputLog() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    for (auto& [id, stream] : streams_) stream.retiring = true;
  }
  Wake();
  thread_.join();
  if (wake_[0] >= 0) ::close(wake_[0]);
  if (wake_[1] >= 0) ::close(wake_[1]);
}

int64_t PluginOutputLog::Add(int fd, const std::string& label) {
  ::fcntl(fd, F_SETFL, ::fcntl(fd, F_GETFL) | O_NONBLOCK);
  int64_t id;
  {
    absl::MutexLock lock(&mu_);
    id = next_id_++;
    Stream& s = streams_[id];
    s.fd = fd;
    s.prefix = absl::StrCat("plugin ", EscapeForLog(label, 512), ": ");
  }
  Wake();
  return id;
}

void PluginOutputLog::Retire(int64_t id) {
  absl::MutexLock lock(&mu_);
  auto it = streams_.find(id);
  if (it == streams_.end()) return;
  it->second.retiring = true;
  Wake();
  auto gone = [this, id]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return !streams_.contains(id); };
  mu_.Await(absl::Condition(&gone));
}

void PluginOutputLog::Wake() {
  const char byte = 0;
  if (::write(wake_[1], &byte, 1) < 0) {
    // Full: a wake-up is pending already.
  }
}

void PluginOutputLog::Run() {
  std::vector<pollfd> fds;
  std::vector<int64_t> ids;
  while (true) {
    int timeout_ms = -1;
    fds.assign(1, pollfd{wake_[0], POLLIN, 0});
    ids.assign(1, 0);
    {
      absl::MutexLock lock(&mu_);
      for (auto it = streams_.begin(); it != streams_.end();) {
        if (!it->second.retiring) {
          ++it;
          continue;
        }
        ReadSome(it->second, kRetireBytes);
        Finish(it->second);
        it = streams_.erase(it);
      }
      if (stopping_) return;
      const Clock::time_point now = Clock::now();
      for (auto& [id, s] : streams_) {
        fds.push_back(pollfd{s.fd, POLLIN, 0});
        ids.push_back(id);
        if (s.suppressed > 0) {
          const auto left =
              std::chrono::ceil<std::chrono::milliseconds>(s.window_start + options_.window - now);
          const int ms = static_cast<int>(std::max<int64_t>(0, left.count()));
          timeout_ms = timeout_ms < 0 ? ms : std::min(timeout_ms, ms);
        }
      }
    }
    const int ready = ::poll(fds.data(), fds.size(), timeout_ms);
    if (ready < 0 && errno != EINTR) {
      spdlog::error("plugin output: poll: {}", std::strerror(errno));
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    if (fds[0].revents != 0) {
      char drain[256];
      while (::read(wake_[0], drain, sizeof drain) > 0) {
      }
    }
    absl::MutexLock lock(&mu_);
    for (size_t i = 1; i < fds.size(); ++i) {
      if (fds[i].revents == 0) continue;
      auto it = streams_.find(ids[i]);
      if (it == streams_.end()) continue;
      if (!ReadSome(it->second, kTurnBytes)) {
        Finish(it->second);
        streams_.erase(it);
      }
    }
    const Clock::time_point now = Clock::now();
    for (auto& [id, s] : streams_) {
      if (s.suppressed > 0 && now - s.window_start >= options_.window) FlushSuppressed(s);
    }
  }
}

bool PluginOutputLog::ReadSome(Stream& s, size_t max_bytes) {
  for (size_t read = 0; read < max_bytes;) {
    const ssize_t n = ::read(s.fd, buffer_.data(), buffer_.size());
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) return true;
    if (n <= 0) return false;
    Consume(s, buffer_.data(), static_cast<size_t>(n));
    read += static_cast<size_t>(n);
  }
  return true;
}

void PluginOutputLog::Consume(Stream& s, const char* data, size_t size) {
  while (size > 0) {
    const auto* newline = static_cast<const char*>(std::memchr(data, '\n', size));
    const size_t take = newline != nullptr ? static_cast<size_t>(newline - data) : size;
    const size_t room = options_.max_line_bytes - std::min(options_.max_line_bytes, s.line.size());
    s.line.append(data, std::min(take, room));
    s.line_bytes += take;
    if (newline == nullptr) return;
    EndLine(s);
    data += take + 1;
    size -= take + 1;
  }
}

void PluginOutputLog::EndLine(Stream& s) {
  std::string line = std::move(s.line);
  const size_t bytes = s.line_bytes;
  s.line.clear();
  s.line_bytes = 0;
  const bool whole = bytes == line.size();
  // A CRLF line ending is a line ending; any other CR is escaped.
  if (whole && !line.empty() && line.back() == '\r') line.pop_back();
  if (line.empty()) return;
  const Clock::time_point now = Clock::now();
  if (now - s.window_start >= options_.window) {
    FlushSuppressed(s);
    s.window_start = now;
    s.window_lines = 0;
  }
  if (s.window_lines >= options_.lines_per_second) {
    ++s.suppressed;
    return;
  }
  ++s.window_lines;
  bool cut = false;
  std::string text = EscapeForLog(line, options_.max_line_bytes, &cut);
  if (cut || !whole) absl::StrAppend(&text, " [truncated: ", bytes, " bytes]");
  Emit(s.prefix + text);
}

void PluginOutputLog::FlushSuppressed(Stream& s) {
  if (s.suppressed == 0) return;
  Emit(absl::StrCat(s.prefix, "(suppressed ", s.suppressed, " lines: at most ",
                    options_.lines_per_second, " a second per plugin host are logged)"));
  s.suppressed = 0;
}

void PluginOutputLog::Finish(Stream& s) {
  if (s.line_bytes > 0) EndLine(s);
  FlushSuppressed(s);
  ::close(s.fd);
  s.fd = -1;
}

void PluginOutputLog::Emit(const std::string& line) {
  if (options_.sink) {
    options_.sink(line);
  } else {
    spdlog::info("{}", line);
  }
}

}  // namespace rpgpe
