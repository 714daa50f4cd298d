// Frame sequences for `bokeh render`: file-name patterns (shot.####.exr,
// shot.%04d.exr, shot.@@@@.exr), frame lists (1001-1100, 1001-1100x2,
// 1001,1005,1010-1020), and the prefetching loop (a reader thread with a
// one-frame queue, so frame N+1 is read while frame N is computed).
#pragma once
#include <condition_variable>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace bokeh::pipeline {

// A file name with one frame-number field.  `#` and `@` each stand for one
// digit (`####` = 4 digits, zero padded; `#` alone = 1 digit, no padding), `%0Nd`
// / `%d` is printf style.  A frame number wider than the padding is written in
// full; negative frames keep their sign (-001).
struct FramePattern {
  std::string prefix, suffix;
  int padding = 0;
  bool is_sequence = false;  // false: a plain file name, `format` returns it
  std::string text;          // as given
  std::string format(int frame) const;
};
// Parses; a name with no field is a plain file (is_sequence = false).  Throws
// bokeh::UsageError for two fields or a malformed %d.
FramePattern parse_pattern(const std::string& s);

// "1001-1100", "1001-1100x2", "1001", "1001,1005,1010-1020" (items joined by
// commas, each a frame or a range with an optional xSTEP).  Order is kept,
// duplicates are removed (first one wins).  Throws bokeh::UsageError naming the
// bad item.
std::vector<int> parse_frames(const std::string& s);
// "1001-1005,1007" style, for logs.
std::string frames_to_string(const std::vector<int>& frames);

enum class FrameStatus { Done, Skipped, Failed, Missing };
const char* status_name(FrameStatus s);

struct FrameResult {
  int frame = 0;
  std::string input, output;
  FrameStatus status = FrameStatus::Done;
  std::string message;  // why it failed / was skipped
  double ms = 0;
};

struct Summary {
  std::vector<FrameResult> frames;
  int count(FrameStatus s) const;
  bool ok() const { return count(FrameStatus::Failed) == 0 && count(FrameStatus::Missing) == 0; }
  std::string line() const;  // "5 frames: 4 done, 0 skipped, 1 failed (1003), 0 missing"
};

// The prefetching loop.  `load(i)` runs on the reader thread for job i (in
// order), at most one job ahead of `process`: load(i + 1) starts once
// process(i) has begun, so the next frame's read overlaps this frame's compute
// and at most two frames are in memory; `process(i, T&&)` runs on the
// calling thread.  An exception from `load` is handed to `on_error(i, what)`
// instead of `process`; so is one from `process`.  Jobs are indices into the
// caller's list.
template <class T>
void prefetch_loop(size_t n, const std::function<T(size_t)>& load, const std::function<void(size_t, T&&)>& process,
                   const std::function<void(size_t, const std::string&)>& on_error) {
  struct Slot {
    size_t index;
    std::optional<T> value;
    std::string error;
  };
  std::mutex m;
  std::condition_variable cv;
  std::optional<Slot> slot;  // the one-frame queue
  bool stop = false;
  std::thread reader([&] {
    for (size_t i = 0; i < n; ++i) {
      {
        // read frame i only once frame i-1 has been taken: at most one frame
        // waits while one renders
        std::unique_lock<std::mutex> lk(m);
        cv.wait(lk, [&] { return !slot.has_value() || stop; });
        if (stop) return;
      }
      Slot s{i, std::nullopt, ""};
      try {
        s.value.emplace(load(i));
      } catch (const std::exception& e) {
        s.error = e.what();
        if (s.error.empty()) s.error = "unknown error";
      }
      std::lock_guard<std::mutex> lk(m);
      if (stop) return;
      slot.emplace(std::move(s));
      cv.notify_all();
    }
  });
  try {
    for (size_t k = 0; k < n; ++k) {
      Slot s{0, std::nullopt, ""};
      {
        std::unique_lock<std::mutex> lk(m);
        cv.wait(lk, [&] { return slot.has_value(); });
        s = std::move(*slot);
        slot.reset();
        cv.notify_all();
      }
      if (!s.error.empty()) {
        on_error(s.index, s.error);
        continue;
      }
      try {
        process(s.index, std::move(*s.value));
      } catch (const std::exception& e) {
        on_error(s.index, e.what());
      }
    }
  } catch (...) {
    {
      std::lock_guard<std::mutex> lk(m);
      stop = true;
      cv.notify_all();
    }
    reader.join();
    throw;
  }
  reader.join();
}

}  // namespace bokeh::pipeline
