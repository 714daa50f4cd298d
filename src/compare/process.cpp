#include "compare/process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <sys/time.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <thread>

namespace bokeh::compare {

const char* status_name(ProcessResult::Status s) {
  switch (s) {
    case ProcessResult::Status::Ok: return "ok";
    case ProcessResult::Status::Failed: return "failed";
    case ProcessResult::Status::Crashed: return "crashed";
    case ProcessResult::Status::Timeout: return "timeout";
    case ProcessResult::Status::NotStarted: return "not started";
  }
  return "?";
}

std::string describe(const ProcessResult& r, double timeout_s) {
  switch (r.status) {
    case ProcessResult::Status::Ok: return "exit 0";
    case ProcessResult::Status::Failed: return "exit " + std::to_string(r.exit_code);
    case ProcessResult::Status::Crashed: {
      const char* d = strsignal(r.signal);
      return "signal " + std::to_string(r.signal) + (d ? std::string(" (") + d + ")" : "");
    }
    case ProcessResult::Status::Timeout: {
      char b[64];
      std::snprintf(b, sizeof b, "timeout after %g s", timeout_s);
      return b;
    }
    case ProcessResult::Status::NotStarted: return "not started: " + r.error;
  }
  return "?";
}

namespace {
int open_pidfd(pid_t pid) {
#ifdef SYS_pidfd_open
  return (int)syscall(SYS_pidfd_open, pid, 0);
#else
  errno = ENOSYS;
  return -1;
#endif
}
}  // namespace

ProcessResult run_process(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path) {
  ProcessResult r;
  if (argv.empty()) {
    r.error = "empty command";
    return r;
  }
  // everything the child needs, prepared before fork (the child only calls
  // async-signal-safe functions)
  std::vector<char*> av;
  for (auto& a : argv) av.push_back(const_cast<char*>(a.c_str()));
  av.push_back(nullptr);
  int logfd = open(log_path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (logfd < 0) {
    r.error = log_path + ": " + std::strerror(errno);
    return r;
  }
  int nullfd = open("/dev/null", O_RDONLY | O_CLOEXEC);
  const bool has_slash = argv[0].find('/') != std::string::npos;
  auto t0 = std::chrono::steady_clock::now();
  pid_t pid = fork();
  if (pid < 0) {
    r.error = std::string("fork: ") + std::strerror(errno);
    close(logfd);
    if (nullfd >= 0) close(nullfd);
    return r;
  }
  if (pid == 0) {
    setpgid(0, 0);
    dup2(logfd, 1);
    dup2(logfd, 2);
    if (nullfd >= 0) dup2(nullfd, 0);
    if (has_slash) execv(av[0], av.data());
    else execvp(av[0], av.data());
    const char msg[] = "bokeh compare: cannot execute the command\n";
    ssize_t ignored = write(2, msg, sizeof msg - 1);
    (void)ignored;
    _exit(127);
  }
  setpgid(pid, pid);  // also from the parent, so a kill cannot race the child's own call
  close(logfd);
  if (nullfd >= 0) close(nullfd);

  bool timed_out = false;
  int pfd = open_pidfd(pid);
  if (pfd >= 0) {
    struct pollfd p = {pfd, POLLIN, 0};
    for (;;) {
      int ms = -1;
      if (timeout_s > 0) {
        double left = timeout_s * 1000.0 -
                      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
        if (left <= 0) {
          timed_out = true;
          break;
        }
        ms = (int)std::min(left + 1.0, (double)INT_MAX);
      }
      int k = poll(&p, 1, ms);
      if (k > 0) break;
      if (k < 0 && errno != EINTR) break;
    }
    close(pfd);
  } else {
    // no pidfd: poll waitid without reaping, 1 ms steps
    for (;;) {
      siginfo_t si;
      si.si_pid = 0;
      if (waitid(P_PID, pid, &si, WEXITED | WNOHANG | WNOWAIT) == 0 && si.si_pid == pid) break;
      if (timeout_s > 0 &&
          std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() > timeout_s) {
        timed_out = true;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
  }
  auto t1 = std::chrono::steady_clock::now();
  if (timed_out) kill(-pid, SIGKILL);
  int st = 0;
  struct rusage ru;
  std::memset(&ru, 0, sizeof ru);
  while (wait4(pid, &st, 0, &ru) < 0 && errno == EINTR) {
  }
  if (timed_out) kill(-pid, SIGKILL);  // anything left in the group
  r.wall_ms = std::chrono::duration<double, std::milli>(t1 - t0).count();
  r.maxrss_kib = ru.ru_maxrss;
  if (timed_out) {
    r.status = ProcessResult::Status::Timeout;
  } else if (WIFEXITED(st)) {
    r.exit_code = WEXITSTATUS(st);
    r.status = r.exit_code == 0 ? ProcessResult::Status::Ok : ProcessResult::Status::Failed;
  } else if (WIFSIGNALED(st)) {
    r.signal = WTERMSIG(st);
    r.status = ProcessResult::Status::Crashed;
  } else {
    r.status = ProcessResult::Status::Failed;
  }
  return r;
}

std::vector<std::string> split_words(const std::string& s) {
  std::vector<std::string> out;
  std::string cur;
  bool have = false;
  size_t i = 0;
  while (i < s.size()) {
    char c = s[i];
    if (c == ' ' || c == '\t' || c == '\n') {
      if (have) out.push_back(cur);
      cur.clear();
      have = false;
      ++i;
    } else if (c == '\'') {
      size_t e = s.find('\'', i + 1);
      if (e == std::string::npos) e = s.size();
      cur += s.substr(i + 1, e - i - 1);
      have = true;
      i = e + 1;
    } else if (c == '"') {
      ++i;
      while (i < s.size() && s[i] != '"') {
        if (s[i] == '\\' && i + 1 < s.size() && (s[i + 1] == '"' || s[i + 1] == '\\')) ++i;
        cur += s[i++];
      }
      ++i;
      have = true;
    } else if (c == '\\' && i + 1 < s.size()) {
      cur += s[i + 1];
      have = true;
      i += 2;
    } else {
      cur += c;
      have = true;
      ++i;
    }
  }
  if (have) out.push_back(cur);
  return out;
}

std::string shell_quote(const std::string& s) {
  bool safe = !s.empty();
  for (char c : s)
    if (!(std::isalnum((unsigned char)c) || std::strchr("/._-+=:,@%", c))) safe = false;
  if (safe) return s;
  std::string o = "'";
  for (char c : s) {
    if (c == '\'') o += "'\\''";
    else o += c;
  }
  return o + "'";
}

std::string self_exe() {
  char buf[PATH_MAX];
  ssize_t n = readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) return "";
  buf[n] = 0;
  return buf;
}

void Hasher::add(const void* p, size_t n) {
  const unsigned char* b = static_cast<const unsigned char*>(p);
  for (size_t i = 0; i < n; ++i) {
    h ^= b[i];
    h *= 1099511628211ull;
  }
}
void Hasher::add(const std::string& s) {
  add(s.data(), s.size());
  add("\0", 1);
}
bool Hasher::add_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  add(path);
  if (!f) {
    add("<missing>");
    return false;
  }
  char buf[1 << 16];
  uint64_t n = 0;
  while (f) {
    f.read(buf, sizeof buf);
    std::streamsize k = f.gcount();
    if (k <= 0) break;
    add(buf, (size_t)k);
    n += (uint64_t)k;
  }
  add(&n, sizeof n);
  return true;
}
std::string Hasher::hex() const {
  char b[17];
  std::snprintf(b, sizeof b, "%016llx", (unsigned long long)h);
  return b;
}

}  // namespace bokeh::compare
