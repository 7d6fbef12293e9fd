// FrameBudget and PixelRate, without gRPC: master_service.cpp gives each session's frames
// their holds and takes their pixels from the session's rate.
#pragma once

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <string>

#include "common/error.h"

namespace brickray::master {

// The master's frame memory (MasterServeOptions::frameMemory): a frame holds its bytes from
// its start until it is written, dropped or cancelled (the hold goes with it, and its last
// copy gives the bytes back).
class FrameBudget {
 public:
  // `what` names the budget and its option in errors.
  explicit FrameBudget(uint64_t limit, std::string what = "this master's frame memory (brickray-master --frame-memory-mb)")
      : limit_(limit), what_(std::move(what)) {}
  struct Hold {
    Hold(FrameBudget* b, uint64_t n) : budget(b), bytes(n) {}
    Hold(const Hold&) = delete;
    Hold& operator=(const Hold&) = delete;
    ~Hold() { budget->used_ -= bytes; }
    FrameBudget* budget;
    uint64_t bytes;
  };
  using HoldPtr = std::shared_ptr<const Hold>;
  // A frame of width x height (progressive: copied once more).
  Result<HoldPtr> reserve(int width, int height, bool progressive) {
    const uint64_t bytes = uint64_t(width) * uint64_t(height) * 5 * sizeof(float) * (progressive ? 2 : 1);
    uint64_t used = used_.load();
    do {
      if (used + bytes > limit_) {
        char buf[480];
        std::snprintf(buf, sizeof buf,
                      "frame memory: a %dx%d frame needs %.1f MB, and %.1f MB of the %.1f MB of %s are held by "
                      "frames rendering or not yet read by their clients; ask for a smaller image, or read the "
                      "frames asked for",
                      width, height, double(bytes) / 1e6, double(used) / 1e6, double(limit_) / 1e6, what_.c_str());
        return resourceExhausted(buf);
      }
    } while (!used_.compare_exchange_weak(used, used + bytes));
    return std::make_shared<const Hold>(this, bytes);
  }
  uint64_t used() const { return used_.load(); }
  uint64_t limit() const { return limit_; }

 private:
  std::atomic<uint64_t> used_{0};
  uint64_t limit_;
  std::string what_;
};

// A session's pixels per second (brickray-master --max-pixels-per-second): a token bucket that
// fills at `rate` pixels a second up to one second's worth; a frame takes its pixels when it
// starts. A frame larger than a second's worth starts only from a full bucket, which it leaves
// in debt. Not thread-safe (the session's lock).
class PixelRate {
 public:
  using Clock = std::chrono::steady_clock;
  explicit PixelRate(uint64_t rate) : rate_(double(rate)), tokens_(double(rate)) {}  // 0: unlimited
  // Takes `pixels` at `now`; false (taking nothing) when the session has used its rate.
  bool take(uint64_t pixels, Clock::time_point now) {
    if (rate_ <= 0) return true;
    if (started_) tokens_ = std::min(rate_, tokens_ + rate_ * std::chrono::duration<double>(now - last_).count());
    started_ = true;
    last_ = now;
    const double need = std::min(double(pixels), rate_);
    if (need > tokens_) return false;
    tokens_ -= double(pixels);
    return true;
  }
  uint64_t rate() const { return uint64_t(rate_); }

 private:
  double rate_, tokens_;
  bool started_ = false;
  Clock::time_point last_{};
};

}  // namespace brickray::master
