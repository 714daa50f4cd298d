#include "cli/args.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "core/error.h"

namespace bokeh {

Args::Args(std::string command, std::string usage, std::vector<OptSpec> specs, std::string example)
    : cmd_(std::move(command)), usage_(std::move(usage)), example_(std::move(example)), specs_(std::move(specs)) {
  specs_.push_back({"--verbose", "-v", "", "more log output"});
  specs_.push_back({"--quiet", "-q", "", "errors only"});
  specs_.push_back({"--help", "-h", "", "this help"});
}

void Args::parse(int argc, char** argv, int first) {
  for (int i = first; i < argc; ++i) {
    std::string a = argv[i];
    if (a.size() > 1 && a[0] == '-' && !(a.size() > 1 && (std::isdigit((unsigned char)a[1]) || a[1] == '.'))) {
      std::string val;
      bool inline_val = false;
      size_t eq = a.find('=');
      if (a.rfind("--", 0) == 0 && eq != std::string::npos) {
        val = a.substr(eq + 1);
        a = a.substr(0, eq);
        inline_val = true;
      }
      const OptSpec* s = nullptr;
      for (auto& sp : specs_)
        if (sp.name == a || (!sp.alias.empty() && sp.alias == a)) s = &sp;
      if (!s) throw UsageError("unknown option " + a + " (see bokeh " + cmd_ + " --help)");
      if (s->name == "--help") { help_ = true; continue; }
      if (s->value.empty()) {
        if (inline_val) throw UsageError(s->name + " takes no value");
        vals_[s->name] = "1";
      } else {
        if (!inline_val) {
          if (i + 1 >= argc) throw UsageError(s->name + " needs a value (" + s->value + ")");
          val = argv[++i];
        }
        vals_[s->name] = val;
      }
    } else {
      pos_.push_back(a);
    }
  }
}

bool Args::has(const std::string& n) const { return vals_.count(n) > 0; }
std::string Args::get(const std::string& n, const std::string& def) const {
  auto it = vals_.find(n);
  return it == vals_.end() ? def : it->second;
}
double Args::number(const std::string& n, double def) const {
  auto it = vals_.find(n);
  if (it == vals_.end()) return def;
  char* end = nullptr;
  double v = std::strtod(it->second.c_str(), &end);
  if (end == it->second.c_str() || *end != '\0' || !std::isfinite(v))
    throw UsageError(n + " = \"" + it->second + "\": must be a finite number");
  return v;
}
int Args::integer(const std::string& n, int def) const {
  auto it = vals_.find(n);
  if (it == vals_.end()) return def;
  char* end = nullptr;
  long v = std::strtol(it->second.c_str(), &end, 10);
  if (end == it->second.c_str() || *end != '\0')
    throw UsageError(n + " = \"" + it->second + "\": must be an integer");
  return (int)v;
}

std::string Args::help() const {
  std::ostringstream o;
  o << "usage: " << usage_ << "\n\noptions:\n";
  for (auto& s : specs_) {
    std::string l = "  " + (s.alias.empty() ? "" : s.alias + ", ") + s.name + (s.value.empty() ? "" : " " + s.value);
    o << l;
    if (l.size() < 32) o << std::string(32 - l.size(), ' ');
    else o << "\n" << std::string(32, ' ');
    o << s.help << "\n";
  }
  o << "\nexample:\n  " << example_ << "\n";
  return o.str();
}

bool Args::start(int argc, char** argv, int first) {
  parse(argc, argv, first);
  if (help_) {
    std::printf("%s", help().c_str());
    return false;
  }
  set_log_level(has("--quiet") ? 0 : has("--verbose") ? 2 : 1);
  return true;
}

}  // namespace bokeh
