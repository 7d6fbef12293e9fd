// A fixed-size table of objects made on first use, by whichever thread needs one first: the
// value selector's cell-bit groups and the in-place VDB source's brick slots, so that a sparse
// volume in a huge box holds them only where rays go (one pointer per entry besides).
// Lock-free: racing threads may each make an entry, the first one published is kept and the
// others are discarded, so `make` must give equal objects. Entries are freed with the table.
#pragma once

#include <atomic>
#include <cstddef>
#include <memory>

namespace brickray::render {

template <class T>
class LazyTable {
 public:
  LazyTable() = default;
  ~LazyTable() { clear(); }
  LazyTable(const LazyTable&) = delete;
  LazyTable& operator=(const LazyTable&) = delete;

  // n empty entries (any made before are freed).
  void reset(size_t n) {
    clear();
    n_ = n;
    slots_.reset(new std::atomic<T*>[n]);
    for (size_t i = 0; i < n; ++i) slots_[i].store(nullptr, std::memory_order_relaxed);
  }
  size_t size() const { return n_; }

  // Entry i, made by make() (returning std::unique_ptr<T>) when there is none yet.
  template <class Make>
  T& get(size_t i, Make&& make) const {
    T* p = slots_[i].load(std::memory_order_acquire);
    if (p) return *p;
    std::unique_ptr<T> made = make();
    T* expected = nullptr;
    if (slots_[i].compare_exchange_strong(expected, made.get(), std::memory_order_acq_rel, std::memory_order_acquire))
      return *made.release();
    return *expected;  // another thread made it first
  }

  // Calls fn(entry) for every entry made so far.
  template <class Fn>
  void forEachMade(Fn&& fn) const {
    for (size_t i = 0; i < n_; ++i)
      if (const T* p = slots_[i].load(std::memory_order_acquire)) fn(*p);
  }
  size_t pointerBytes() const { return n_ * sizeof(std::atomic<T*>); }

 private:
  void clear() {
    for (size_t i = 0; i < n_; ++i) delete slots_[i].load(std::memory_order_relaxed);
    n_ = 0;
  }
  size_t n_ = 0;
  std::unique_ptr<std::atomic<T*>[]> slots_;
};

}  // namespace brickray::render
