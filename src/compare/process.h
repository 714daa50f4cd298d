// Child processes for the harness: run with a timeout, wall clock and peak
// memory (ru_maxrss from wait4), output to a log file; shell-style words.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace bokeh::compare {

struct ProcessResult {
  enum class Status { Ok, Failed, Crashed, Timeout, NotStarted };
  Status status = Status::NotStarted;
  int exit_code = -1;   // when it exited
  int signal = 0;       // when a signal ended it
  double wall_ms = 0;   // fork to reaping
  long maxrss_kib = 0;  // the child's (and its reaped descendants') peak resident set
  std::string error;    // why it did not start
};
const char* status_name(ProcessResult::Status s);
// "exit 3", "signal 11 (Segmentation fault)", "timeout after 5 s", ...
std::string describe(const ProcessResult& r, double timeout_s);

// Runs argv (argv[0] an absolute path or found on PATH) in its own process
// group, stdin from /dev/null, stdout and stderr appended to `log_path`.
// timeout_s <= 0: no limit. On timeout the whole group is killed (SIGKILL).
ProcessResult run_process(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path);

// Starts a helper process that does the fork and exec of every later
// run_process (from any thread) and reports back. On Linux a child's
// ru_maxrss includes the address space it had before exec, i.e. a copy of its
// parent's: children forked straight from bokeh (about 45 MiB of private
// pages from its libraries before it holds any image) would report at least
// that. `helper` is the bokeh-spawn program (a few MiB); when it is missing,
// the helper is a fork of this process, started now, before it grows.
// Without a helper (or if it fails) run_process forks directly. Returns false
// if no helper could be started.
bool start_spawn_server(const std::string& helper = "");
// The helper's loop on a SOCK_SEQPACKET socket (bokeh-spawn's main).
[[noreturn]] void spawn_server_main(int sock);
// bokeh-spawn beside the running executable ("" if there is none).
std::string spawn_helper_path();

// Splits a command line into words the way a POSIX shell would for plain
// words, '...' and "..." quotes and backslashes (no expansions).
std::vector<std::string> split_words(const std::string& s);
// Quotes a word for /bin/sh when it needs it.
std::string shell_quote(const std::string& s);

// The absolute path of this executable (/proc/self/exe).
std::string self_exe();

// 64-bit FNV-1a, incremental.
struct Hasher {
  uint64_t h = 1469598103934665603ull;
  void add(const void* p, size_t n);
  void add(const std::string& s);                // the bytes and a separator
  bool add_file(const std::string& path);        // path, size and contents; false if unreadable
  std::string hex() const;
};

}  // namespace bokeh::compare
