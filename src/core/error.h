// Error type used across the library. Library code throws bokeh::Error with a
// message that names the file, the field and the rule; only src/cli turns it
// into an exit status.
#pragma once
#include <stdexcept>
#include <string>

namespace bokeh {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& msg) : std::runtime_error(msg) {}
};

// A command-line mistake (unknown option, missing value): exit status 2.
class UsageError : public Error {
 public:
  explicit UsageError(const std::string& msg) : Error(msg) {}
};

// Log levels for the whole tool: 0 = quiet (errors only), 1 = normal, 2 = verbose.
int log_level();
void set_log_level(int level);
void log_info(const std::string& msg);     // level >= 1
void log_verbose(const std::string& msg);  // level >= 2
void log_warn(const std::string& msg);     // always unless quiet; prefixed "WARNING:"

// A one-line progress bar on stderr (only when stderr is a terminal or
// BOKEH_PROGRESS=1, and the log level is >= 1).
class Progress {
 public:
  Progress(std::string label, long total);
  ~Progress();
  void update(long done);
  void finish();

 private:
  std::string label_;
  long total_;
  long last_pct_ = -1;
  bool enabled_;
  bool finished_ = false;
};

}  // namespace bokeh
