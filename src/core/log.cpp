#include <unistd.h>

#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <mutex>

#include "core/error.h"

namespace bokeh {
namespace {
std::atomic<int> g_level{1};
std::mutex g_mu;
}  // namespace

int log_level() { return g_level.load(); }
void set_log_level(int level) { g_level.store(level); }

void log_info(const std::string& msg) {
  if (g_level.load() < 1) return;
  std::lock_guard<std::mutex> lk(g_mu);
  std::fprintf(stderr, "%s\n", msg.c_str());
}
void log_verbose(const std::string& msg) {
  if (g_level.load() < 2) return;
  std::lock_guard<std::mutex> lk(g_mu);
  std::fprintf(stderr, "%s\n", msg.c_str());
}
void log_warn(const std::string& msg) {
  if (g_level.load() < 1) return;
  std::lock_guard<std::mutex> lk(g_mu);
  std::fprintf(stderr, "WARNING: %s\n", msg.c_str());
}

Progress::Progress(std::string label, long total) : label_(std::move(label)), total_(total) {
  const char* env = std::getenv("BOKEH_PROGRESS");
  bool tty = isatty(2);
  enabled_ = log_level() >= 1 && total_ > 0 && (env ? env[0] == '1' : tty);
}
Progress::~Progress() { finish(); }
void Progress::update(long done) {
  if (!enabled_ || finished_) return;
  long pct = total_ ? (100 * done) / total_ : 100;
  if (pct == last_pct_) return;
  last_pct_ = pct;
  int bar = (int)(pct * 30 / 100);
  std::lock_guard<std::mutex> lk(g_mu);
  std::fprintf(stderr, "\r%s [%.*s%*s] %3ld%%", label_.c_str(), bar,
               "==============================", 30 - bar, "", pct);
  std::fflush(stderr);
}
void Progress::finish() {
  if (!enabled_ || finished_) return;
  update(total_);
  finished_ = true;
  std::lock_guard<std::mutex> lk(g_mu);
  std::fprintf(stderr, "\n");
}

}  // namespace bokeh
