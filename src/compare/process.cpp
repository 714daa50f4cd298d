#include "compare/process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/syscall.h>
#include <sys/time.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <map>
#include <mutex>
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

namespace {
ProcessResult run_direct(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path);

// ---- the spawn server ----------------------------------------------------------------
// Requests and replies are SOCK_SEQPACKET messages (one each, never split):
//   request: u64 id, f64 timeout, u32 count, count x (u32 length, bytes): log path, then argv
//   reply:   u64 id, i32 status, i32 exit code, i32 signal, f64 wall ms, i64 maxrss KiB, u32 length, error
struct Writer {
  std::string b;
  template <class T> void put(T v) { b.append(reinterpret_cast<const char*>(&v), sizeof v); }
  void str(const std::string& s) {
    put<uint32_t>((uint32_t)s.size());
    b += s;
  }
};
struct Reader {
  const char* p;
  const char* e;
  bool ok = true;
  template <class T> T get() {
    T v{};
    if (e - p < (long)sizeof v) { ok = false; return v; }
    std::memcpy(&v, p, sizeof v);
    p += sizeof v;
    return v;
  }
  std::string str() {
    uint32_t n = get<uint32_t>();
    if (!ok || e - p < (long)n) { ok = false; return ""; }
    std::string s(p, n);
    p += n;
    return s;
  }
};

int g_sock = -1;  // the harness's end
std::mutex g_mu;
std::condition_variable g_cv;
std::map<uint64_t, ProcessResult> g_replies;
bool g_reading = false, g_dead = false;
uint64_t g_next_id = 1;

}  // namespace

[[noreturn]] void spawn_server_main(int sock) {
  signal(SIGCHLD, SIG_IGN);  // workers are reaped by the kernel
  std::vector<char> buf(1 << 20);
  for (;;) {
    ssize_t n = recv(sock, buf.data(), buf.size(), 0);
    if (n <= 0) {
      if (n < 0 && errno == EINTR) continue;
      _exit(0);  // the harness is gone
    }
    Reader rd{buf.data(), buf.data() + n};
    uint64_t id = rd.get<uint64_t>();
    double timeout = rd.get<double>();
    uint32_t cnt = rd.get<uint32_t>();
    std::vector<std::string> v;
    for (uint32_t i = 0; i < cnt && rd.ok; ++i) v.push_back(rd.str());
    pid_t w = fork();
    if (w > 0) continue;
    ProcessResult r;
    if (w < 0) {
      r.error = std::string("fork: ") + std::strerror(errno);
    } else {
      // a worker: run this request and answer
      signal(SIGCHLD, SIG_DFL);  // so that wait4 sees its child
      if (!rd.ok || v.empty()) {
        r.error = "bad request to the spawn helper";
      } else {
        std::string log = v[0];
        v.erase(v.begin());
        r = run_direct(v, timeout, log);
      }
    }
    Writer wr;
    wr.put<uint64_t>(id);
    wr.put<int32_t>((int32_t)r.status);
    wr.put<int32_t>(r.exit_code);
    wr.put<int32_t>(r.signal);
    wr.put<double>(r.wall_ms);
    wr.put<int64_t>(r.maxrss_kib);
    wr.str(r.error);
    while (send(sock, wr.b.data(), wr.b.size(), MSG_NOSIGNAL) < 0 && errno == EINTR) {
    }
    if (w < 0) continue;
    _exit(0);
  }
}

namespace {
ProcessResult run_via_server(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path) {
  uint64_t id;
  {
    std::lock_guard<std::mutex> l(g_mu);
    id = g_next_id++;
  }
  Writer wr;
  wr.put<uint64_t>(id);
  wr.put<double>(timeout_s);
  wr.put<uint32_t>((uint32_t)argv.size() + 1);
  wr.str(log_path);
  for (auto& a : argv) wr.str(a);
  ssize_t s;
  while ((s = send(g_sock, wr.b.data(), wr.b.size(), MSG_NOSIGNAL)) < 0 && errno == EINTR) {
  }
  if (s < 0) {
    ProcessResult r;
    r.error = std::string("spawn helper: ") + std::strerror(errno);
    return r;
  }
  std::unique_lock<std::mutex> lk(g_mu);
  for (;;) {
    auto it = g_replies.find(id);
    if (it != g_replies.end()) {
      ProcessResult r = it->second;
      g_replies.erase(it);
      return r;
    }
    if (g_dead) {
      ProcessResult r;
      r.error = "the spawn helper died";
      return r;
    }
    if (g_reading) {
      g_cv.wait(lk);
      continue;
    }
    // this thread reads the next reply, whoever it is for
    g_reading = true;
    lk.unlock();
    std::vector<char> buf(1 << 16);
    ssize_t n;
    while ((n = recv(g_sock, buf.data(), buf.size(), 0)) < 0 && errno == EINTR) {
    }
    lk.lock();
    g_reading = false;
    if (n <= 0) {
      g_dead = true;
    } else {
      Reader rd{buf.data(), buf.data() + n};
      ProcessResult r;
      uint64_t rid = rd.get<uint64_t>();
      r.status = (ProcessResult::Status)rd.get<int32_t>();
      r.exit_code = rd.get<int32_t>();
      r.signal = rd.get<int32_t>();
      r.wall_ms = rd.get<double>();
      r.maxrss_kib = (long)rd.get<int64_t>();
      r.error = rd.str();
      if (rd.ok) g_replies[rid] = r;
    }
    g_cv.notify_all();
  }
}
}  // namespace

bool start_spawn_server(const std::string& helper) {
  if (g_sock >= 0) return true;
  int sv[2];
  if (socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0, sv) != 0) return false;
  const bool exec_helper = !helper.empty() && access(helper.c_str(), X_OK) == 0;
  std::string fdarg = std::to_string(sv[1]);
  pid_t pid = fork();
  if (pid < 0) {
    close(sv[0]);
    close(sv[1]);
    return false;
  }
  if (pid == 0) {
    close(sv[0]);
    if (exec_helper) {
      // a small program of its own: its children start from its size, not ours
      int fl = fcntl(sv[1], F_GETFD);
      fcntl(sv[1], F_SETFD, fl & ~FD_CLOEXEC);
      execl(helper.c_str(), helper.c_str(), fdarg.c_str(), (char*)nullptr);
    }
    spawn_server_main(sv[1]);  // no helper program: serve from this fork
  }
  close(sv[1]);
  g_sock = sv[0];
  return true;
}

ProcessResult run_process(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path) {
  if (g_sock >= 0) {
    bool dead;
    {
      std::lock_guard<std::mutex> l(g_mu);
      dead = g_dead;
    }
    if (!dead) return run_via_server(argv, timeout_s, log_path);
  }
  return run_direct(argv, timeout_s, log_path);
}

namespace {
ProcessResult run_direct(const std::vector<std::string>& argv, double timeout_s, const std::string& log_path) {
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

}  // namespace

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

std::string spawn_helper_path() {
  std::string e = self_exe();
  size_t s = e.find_last_of('/');
  if (s == std::string::npos) return "";
  std::string h = e.substr(0, s + 1) + "bokeh-spawn";
  return access(h.c_str(), X_OK) == 0 ? h : "";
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
