// The output of plugin hosts in the worker's log (worker/plugin_sandbox.h).
//
// A host's stdout and stderr are one pipe, whose read end the worker hands
// to a PluginOutputLog. One thread reads every pipe as fast as it fills and
// logs each line as
//
//   plugin PATH: LINE
//
// where LINE is EscapeForLog (common/text.h) of the line, at most
// max_line_bytes of it, then " [truncated: N bytes]" for a longer one; blank
// lines are skipped. So a line can neither forge another log line nor carry
// a terminal escape, and the JSON log format stays one object per line.
// At most lines_per_second lines of one pipe are logged per window (one
// second from its first line); the window's other lines are counted, not
// kept, and one line "plugin PATH: (suppressed N lines: ...)" follows when
// the window ends. Memory is bounded (max_line_bytes per pipe) whatever a
// plugin writes, and the reader waits for nothing but its pipes: a plugin
// writing millions of lines costs the worker a read per 64 KiB, and no log
// line past the limit.
//
// Example:
//   PluginOutputLog output;  // lines to spdlog::info
//   const int64_t id = output.Add(pipe_read_end, "/opt/envs/x.so");
//   ... the host runs, exits and is reaped ...
//   output.Retire(id);  // its last lines logged, the pipe closed
//
// Thread safety: Add and Retire from any thread.
#ifndef RPGPE_WORKER_PLUGIN_OUTPUT_H_
#define RPGPE_WORKER_PLUGIN_OUTPUT_H_

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"

namespace rpgpe {

struct PluginOutputOptions {
  size_t max_line_bytes = 1024;
  int lines_per_second = 100;  // per pipe and window
  std::chrono::milliseconds window{1000};
  // Where the lines go; empty: spdlog::info.
  std::function<void(const std::string& line)> sink;
};

class PluginOutputLog {
 public:
  explicit PluginOutputLog(PluginOutputOptions options = {});
  ~PluginOutputLog();  // Retire of every pipe, then the thread stops

  PluginOutputLog(const PluginOutputLog&) = delete;
  PluginOutputLog& operator=(const PluginOutputLog&) = delete;

  // Takes `fd`, the read end of a pipe (made non-blocking here), whose lines
  // are logged as "plugin LABEL: ..." until its end. Returns its id.
  int64_t Add(int fd, const std::string& label);

  // Logs what the pipe holds now (its last, unterminated line included, and
  // at most 16 MiB), closes it, and returns once that is done; also when a
  // process the host left behind still has the pipe open. Unknown or
  // retired ids are ignored.
  void Retire(int64_t id);

 private:
  struct Stream {
    int fd = -1;
    std::string prefix;  // "plugin LABEL: "
    std::string line;    // the current line's first bytes (at most max_line_bytes)
    size_t line_bytes = 0;
    std::chrono::steady_clock::time_point window_start;
    int window_lines = 0;
    int64_t suppressed = 0;
    bool retiring = false;
  };

  void Run();
  // Reads up to `max_bytes` from s; false at the pipe's end (or an error).
  bool ReadSome(Stream& s, size_t max_bytes) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Consume(Stream& s, const char* data, size_t size) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void EndLine(Stream& s) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void FlushSuppressed(Stream& s) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The last line and the suppressed count logged, the pipe closed.
  void Finish(Stream& s) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Emit(const std::string& line) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Wake();

  const PluginOutputOptions options_;
  int wake_[2] = {-1, -1};  // a byte in wake_[1] makes the thread look at streams_ again

  absl::Mutex mu_;
  std::map<int64_t, Stream> streams_ ABSL_GUARDED_BY(mu_);
  int64_t next_id_ ABSL_GUARDED_BY(mu_) = 1;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<char> buffer_ ABSL_GUARDED_BY(mu_);
  std::thread thread_;
};

}  // namespace rpgpe

#endif  // RPGPE_WORKER_PLUGIN_OUTPUT_H_
