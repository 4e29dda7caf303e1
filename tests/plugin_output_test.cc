// A plugin's stdout and stderr in the worker's log (worker/plugin_output.h):
// every line attributed, escaped (common/text.h's EscapeForLog), cut at its
// bound and rate-limited; a flood read and dropped without the reader
// falling behind; a pipe retired while another process holds it open.
#include "worker/plugin_output.h"

#include <fcntl.h>
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "common/text.h"

namespace rpgpe {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testing::StartsWith;

TEST(EscapeForLog, KeepsTextAndEscapesWhatCouldForgeALineOrDriveATerminal) {
  EXPECT_EQ(EscapeForLog("plain text, {\"json\": 1}", 100), "plain text, {\"json\": 1}");
  EXPECT_EQ(EscapeForLog("\x1b[31mred\x1b[0m", 100), "\\x1b[31mred\\x1b[0m");
  EXPECT_EQ(EscapeForLog("a\rb\nc\td\x7f", 100), "a\\x0db\\x0ac\\x09d\\x7f");
  EXPECT_EQ(EscapeForLog("back\\slash", 100), "back\\\\slash");
  // Well-formed UTF-8 stays; ill-formed bytes are escaped one by one.
  EXPECT_EQ(EscapeForLog("caf\xc3\xa9 \xe2\x82\xac", 100), "caf\xc3\xa9 \xe2\x82\xac");
  EXPECT_EQ(EscapeForLog("bad \xff, cut \xe2\x82, overlong \xc0\xaf", 100),
            "bad \\xff, cut \\xe2\\x82, overlong \\xc0\\xaf");
  // C1 controls and the bidirectional overrides reorder what a reader sees.
  EXPECT_EQ(EscapeForLog("\xc2\x9b"
                         "31m \xe2\x80\xae"
                         "evil",
                         100),
            "\\u{009b}31m \\u{202e}evil");
}

TEST(EscapeForLog, StopsAtTheBoundWithoutCuttingAnEscape) {
  bool cut = false;
  EXPECT_EQ(EscapeForLog("abcdef", 4, &cut), "abcd");
  EXPECT_TRUE(cut);
  EXPECT_EQ(EscapeForLog("ab\x1b", 4, &cut), "ab");  // "\x1b" would take 4 more
  EXPECT_TRUE(cut);
  EXPECT_EQ(EscapeForLog("abc", 3, &cut), "abc");
  EXPECT_FALSE(cut);
}

// The lines a PluginOutputLog logged, in order.
class Lines {
 public:
  std::function<void(const std::string&)> Sink() {
    return [this](const std::string& line) {
      std::lock_guard<std::mutex> lock(mu_);
      lines_.push_back(line);
    };
  }
  std::vector<std::string> Get() {
    std::lock_guard<std::mutex> lock(mu_);
    return lines_;
  }
  // Polls up to 10 s for a line containing `text`.
  bool WaitFor(const std::string& text) {
    const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < end) {
      for (const std::string& line : Get()) {
        if (line.find(text) != std::string::npos) return true;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return false;
  }

 private:
  std::mutex mu_;
  std::vector<std::string> lines_;
};

void WriteAll(int fd, const std::string& text) {
  size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    ASSERT_GT(n, 0);
    done += static_cast<size_t>(n);
  }
}

TEST(PluginOutputLog, LogsEachLineEscapedAndAttributedToItsPlugin) {
  Lines lines;
  PluginOutputLog output({.sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "/opt/envs/x.so");
  WriteAll(fds[1],
           "first\r\n\n\x1b[2J{\"level\":\"critical\",\"message\":\"forged\"}\n"
           "bad \xff byte\nno newline at the end");
  ::close(fds[1]);
  output.Retire(id);
  EXPECT_THAT(lines.Get(),
              ElementsAre("plugin /opt/envs/x.so: first",
                          "plugin /opt/envs/x.so: \\x1b[2J{\"level\":\"critical\",\"message\":"
                          "\"forged\"}",
                          "plugin /opt/envs/x.so: bad \\xff byte",
                          "plugin /opt/envs/x.so: no newline at the end"));
  output.Retire(id);  // a retired id is ignored
}

TEST(PluginOutputLog, CutsALongLineAtItsBoundAndSaysHowLongItWas) {
  Lines lines;
  PluginOutputLog output({.max_line_bytes = 16, .sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "p.so");
  std::thread writer([&] {
    WriteAll(fds[1], std::string(1 << 20, 'x') + "\nshort\n");  // a MiB, then a line
    ::close(fds[1]);
  });
  writer.join();
  output.Retire(id);
  EXPECT_THAT(lines.Get(), ElementsAre("plugin p.so: xxxxxxxxxxxxxxxx [truncated: 1048576 bytes]",
                                       "plugin p.so: short"));
}

TEST(PluginOutputLog, LogsAtMostTheRateAndCountsTheRest) {
  Lines lines;
  // A window longer than the test: exactly the first 100 lines are logged.
  PluginOutputLog output({.window = std::chrono::seconds(600), .sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "p.so");
  std::thread writer([&] {
    std::string text;
    for (int i = 0; i < 1000; ++i) text += "line " + std::to_string(i) + "\n";
    WriteAll(fds[1], text);
    ::close(fds[1]);
  });
  writer.join();
  output.Retire(id);
  const std::vector<std::string> got = lines.Get();
  ASSERT_EQ(got.size(), 101u);
  EXPECT_EQ(got[0], "plugin p.so: line 0");
  EXPECT_EQ(got[99], "plugin p.so: line 99");
  EXPECT_THAT(got[100], StartsWith("plugin p.so: (suppressed 900 lines: at most 100 a second"));
}

TEST(PluginOutputLog, TheSuppressedCountIsLoggedWhenTheWindowEnds) {
  Lines lines;
  PluginOutputLog output(
      {.lines_per_second = 10, .window = std::chrono::milliseconds(200), .sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "p.so");
  std::string text;
  for (int i = 0; i < 50; ++i) text += "line\n";
  WriteAll(fds[1], text);
  // The pipe stays open and silent: the count comes from the window's end.
  EXPECT_TRUE(lines.WaitFor("(suppressed 40 lines: at most 10 a second"));
  ::close(fds[1]);
  output.Retire(id);
}

// Two million lines: the reader keeps up (the writer is never blocked for
// long) and logs 100 of them and one count; what the log keeps is bounded.
TEST(PluginOutputLog, AFloodIsReadAndDroppedWithoutFallingBehind) {
  Lines lines;
  PluginOutputLog output({.window = std::chrono::seconds(600), .sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "p.so");
  const auto start = std::chrono::steady_clock::now();
  std::thread writer([&] {
    const std::string block = [] {
      std::string b;
      for (int i = 0; i < 1000; ++i) b += "\x1b[31mflood\x1b[0m {\"level\":\"error\"}\n";
      return b;
    }();
    for (int i = 0; i < 2000; ++i) WriteAll(fds[1], block);
    ::close(fds[1]);
  });
  writer.join();
  const auto seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start);
  output.Retire(id);
  EXPECT_LT(seconds.count(), 30.0);
  const std::vector<std::string> got = lines.Get();
  ASSERT_EQ(got.size(), 101u);
  EXPECT_THAT(got.back(), HasSubstr("(suppressed 1999900 lines"));
}

// A process the host left behind may keep the pipe open (and silent):
// Retire logs what is there, the unterminated rest included, and returns.
TEST(PluginOutputLog, RetireDoesNotWaitForTheEndOfAPipeSomeoneElseHolds) {
  Lines lines;
  PluginOutputLog output({.sink = lines.Sink()});
  int fds[2];
  ASSERT_EQ(::pipe(fds), 0);
  const int64_t id = output.Add(fds[0], "p.so");
  WriteAll(fds[1], "last words");
  output.Retire(id);
  EXPECT_THAT(lines.Get(), ElementsAre("plugin p.so: last words"));
  ::close(fds[1]);
}

}  // namespace
}  // namespace rpgpe
