#include "experiments/plot.h"

#include <fcntl.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <fstream>
#include <sstream>
#include <vector>

#include "absl/strings/str_cat.h"

extern char** environ;

namespace rpgpe {

absl::Status RunGnuplot(const std::string& gnuplot, const std::string& dir,
                        const std::string& script) {
  const std::string errors = dir + "/gnuplot.log";
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, "/dev/null", O_WRONLY, 0);
  posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, errors.c_str(),
                                   O_WRONLY | O_CREAT | O_TRUNC, 0644);
  // posix_spawn has no chdir before glibc 2.29's _np extension; pass the
  // directory to gnuplot instead (-e "cd '...'").
  const std::string cd = absl::StrCat("cd '", dir, "'");
  std::vector<std::string> args = {gnuplot, "-e", cd, script};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = 0;
  const int rc = posix_spawnp(&pid, gnuplot.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot run '", gnuplot, "' (", std::strerror(rc),
                     "); install gnuplot (Debian: apt-get install gnuplot-nox) or pass --no-plot"));
  }
  int status = 0;
  while (waitpid(pid, &status, 0) < 0 && errno == EINTR) {
  }
  if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return absl::OkStatus();
  std::ifstream in(errors);
  std::stringstream text;
  text << in.rdbuf();
  if (WIFEXITED(status) && WEXITSTATUS(status) == 127) {
    return absl::FailedPreconditionError(
        absl::StrCat("cannot run '", gnuplot,
                     "'; install gnuplot (Debian: apt-get install gnuplot-nox) or pass "
                     "--no-plot"));
  }
  return absl::InternalError(
      absl::StrCat("gnuplot failed on ", dir, "/", script, ": ", text.str()));
}

}  // namespace rpgpe
