// Eviction under pressure with concurrent readers: render-thread-like clients pin and read
// bricks through the lock-free hit path and the DataServer's acquire path while a 16-slot cache
// evicts constantly, and a client "dies" holding pins. Every read must see its own key's
// voxels. Built twice: in the normal suite (label unit) and under ThreadSanitizer (label
// tsan), which checks the pin protocol's happens-before edges (shm_segment.h).
#include <gtest/gtest.h>

#include <unistd.h>

#include <atomic>
#include <cstring>
#include <random>
#include <thread>
#include <vector>

#include "dataserver/shm_segment.h"
#include "dataserver/slot_table.h"

namespace {

using namespace brickray;
using namespace brickray::dataserver;

constexpr int64_t kKeys = 120;
constexpr size_t kBytes = 3000;  // interior [0, 2984), far layer [2984, 3000)
constexpr size_t kFace = 16;
constexpr size_t kInterior = kBytes - kFace;

uint8_t pattern(int64_t key, size_t i) { return uint8_t((key * 131 + int64_t(i) * 7) % 251); }

// Chunks in rows of 10: a brick's far layer is the first kFace bytes of the next chunk in
// its row (zero at the row's end). A test double below the SlotTable's boundary.
class SyntheticLoader final : public ChunkLoader {
 public:
  std::atomic<int> loads{0};
  Status loadInterior(int64_t key, uint8_t* brick) override {
    for (size_t i = 0; i < kInterior; ++i) brick[i] = pattern(key, i);
    ++loads;
    return okStatus();
  }
  int neighbours(int64_t key, int64_t out[7]) override {
    if (key % 10 == 9) return 0;
    out[0] = key + 1;
    return 1;
  }
  void clearFaces(int64_t, uint8_t* brick) override { std::memset(brick + kInterior, 0, kFace); }
  void copyFace(int64_t, uint8_t* brick, int64_t, const uint8_t* n) override { std::memcpy(brick + kInterior, n, kFace); }
};

bool brickIsRight(int64_t key, const uint8_t* p) {
  for (size_t i = 0; i < kInterior; ++i)
    if (p[i] != pattern(key, i)) return false;
  for (size_t i = 0; i < kFace; ++i)
    if (p[kInterior + i] != (key % 10 == 9 ? 0 : pattern(key + 1, i))) return false;
  return true;
}

TEST(SlotTableStress, EvictionUnderConcurrentReadersNeverServesAnotherKey) {
  auto layout = segmentLayout(16 * 4096, kBytes, kKeys);
  ASSERT_TRUE(layout.ok());
  auto seg = Segment::create("/brickray-stress-" + std::to_string(getpid()), *layout);
  ASSERT_TRUE(seg.ok()) << seg.error().toString();
  SyntheticLoader loader;
  SlotTable table(*seg, loader, std::chrono::milliseconds(20000));

  constexpr int kThreads = 4;
  const int iterations = 4000;
  std::atomic<int> wrong{0}, errors{0}, hits{0};
  std::vector<std::thread> threads;
  for (int th = 0; th < kThreads; ++th)
    threads.emplace_back([&, th] {
      auto client = table.attach(1000 + th);
      ASSERT_TRUE(client.ok());
      std::mt19937 rng(uint32_t(th) * 7919u + 1u);
      std::uniform_int_distribution<int64_t> pick(0, kKeys - 1);
      for (int i = 0; i < iterations; ++i) {
        const int64_t key = pick(rng);
        int32_t s = seg->pinIfReady(key, *client);
        if (s >= 0) {
          ++hits;
        } else {
          auto r = table.acquire(key, *client);
          if (!r) {
            ++errors;
            continue;
          }
          s = *r;
        }
        if (!brickIsRight(key, seg->data(uint32_t(s)))) ++wrong;
        seg->unpin(s, *client);
      }
      table.detach(*client);
    });
  // A client that pins bricks and goes away without releasing them (as if SIGKILLed): its
  // pins are reclaimed on detach, while the others keep going.
  threads.emplace_back([&] {
    for (int round = 0; round < 20; ++round) {
      auto client = table.attach(2000 + round);
      ASSERT_TRUE(client.ok());
      for (int64_t k = 0; k < 3; ++k) {
        auto r = table.acquire((round * 17 + k * 31) % kKeys, *client);
        if (r && !brickIsRight((round * 17 + k * 31) % kKeys, seg->data(uint32_t(*r)))) ++wrong;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
      table.detach(*client);
    }
  });
  for (auto& t : threads) t.join();

  EXPECT_EQ(wrong.load(), 0) << "a pinned slot held another key's voxels";
  EXPECT_EQ(errors.load(), 0);
  const SlotStats st = table.stats();
  EXPECT_GT(st.evictions, 100u) << "the cache was under pressure";
  EXPECT_GT(hits.load(), 0);
  EXPECT_EQ(st.reclaimedPins, 60u) << "the vanished client's 3 pins × 20 rounds";
  EXPECT_EQ(st.clients, 0u);
  for (uint32_t s = 0; s < seg->slots(); ++s)
    for (uint32_t c = 1; c < kMaxClients; ++c) EXPECT_EQ(seg->slot(s).pins[c].load(), 0u) << "slot " << s;
}

// Loading ahead: prefetch() makes bricks ready without a pin, within its share of the slots
// (beyond it keys are skipped); a client's pin of a prefetched brick counts as used once;
// retention keeps coarse bricks (higher retention) over fine ones of the same recency.
class LevelledLoader final : public ChunkLoader {
 public:
  Status loadInterior(int64_t key, uint8_t* brick) override {
    for (size_t i = 0; i < kInterior; ++i) brick[i] = pattern(key, i);
    return okStatus();
  }
  int neighbours(int64_t, int64_t*) override { return 0; }
  void clearFaces(int64_t, uint8_t* brick) override { std::memset(brick + kInterior, 0, kFace); }
  void copyFace(int64_t, uint8_t*, int64_t, const uint8_t*) override {}
  int retention(int64_t key) override { return key >= 100 ? 2 : 0; }  // keys ≥ 100: a coarse level
};

TEST(SlotTablePrefetch, LoadsAheadWithinItsShareAndCountsUse) {
  auto layout = segmentLayout(16 * 4096, kBytes, kKeys);
  ASSERT_TRUE(layout.ok());
  auto seg = Segment::create("/brickray-prefetch-" + std::to_string(getpid()), *layout);
  ASSERT_TRUE(seg.ok()) << seg.error().toString();
  ASSERT_EQ(seg->slots(), 16u);
  LevelledLoader loader;
  SlotTable table(*seg, loader, std::chrono::milliseconds(2000));
  // A quarter of 16 slots: 4 bricks ahead, the 5th skipped.
  for (int64_t k = 0; k < 4; ++k) {
    auto r = table.prefetch(k, 0.25);
    ASSERT_TRUE(r.ok()) << r.error().toString();
    EXPECT_TRUE(*r) << k;
  }
  auto fifth = table.prefetch(4, 0.25);
  ASSERT_TRUE(fifth.ok());
  EXPECT_FALSE(*fifth);
  SlotStats st = table.stats();
  EXPECT_EQ(st.prefetchLoads, 4u);
  EXPECT_EQ(st.prefetchSkipped, 1u);
  EXPECT_EQ(st.prefetchUsed, 0u);
  // Ready without an acquire: a client's shared-memory pin finds them.
  auto client = table.attach(4242);
  ASSERT_TRUE(client.ok());
  for (int64_t k = 0; k < 2; ++k) {
    const int32_t s = seg->pinIfReady(k, *client);
    ASSERT_GE(s, 0) << k;
    EXPECT_EQ(seg->data(uint32_t(s))[17], pattern(k, 17)) << k;
    EXPECT_EQ(seg->data(uint32_t(s))[kInterior - 1], pattern(k, kInterior - 1)) << k;
    seg->unpin(s, *client);
    seg->unpin(seg->pinIfReady(k, *client), *client);  // a second pin: still one use
  }
  st = table.stats();
  EXPECT_EQ(st.prefetchUsed, 2u);
  // Used ones no longer count against the share: two more fit.
  EXPECT_TRUE(*table.prefetch(5, 0.25));
  EXPECT_TRUE(*table.prefetch(6, 0.25));
  EXPECT_FALSE(*table.prefetch(7, 0.25));
  // A resident brick is not loaded again.
  EXPECT_TRUE(*table.prefetch(0, 0.25));
  EXPECT_EQ(table.stats().prefetchLoads, 6u);
  table.detach(*client);
}

// A brick a client asked for without waiting (progressive frames): load() makes it ready
// without a pin, outside the prefetch share (which it neither needs nor fills), once.
TEST(SlotTablePrefetch, LoadMakesABrickReadyOutsideThePrefetchShare) {
  auto layout = segmentLayout(16 * 4096, kBytes, kKeys);
  ASSERT_TRUE(layout.ok());
  auto seg = Segment::create("/brickray-load-" + std::to_string(getpid()), *layout);
  ASSERT_TRUE(seg.ok()) << seg.error().toString();
  LevelledLoader loader;
  SlotTable table(*seg, loader, std::chrono::milliseconds(2000));
  auto client = table.attach(4243);
  ASSERT_TRUE(client.ok());
  EXPECT_LT(seg->pinIfReady(3, *client), 0) << "not resident yet";
  for (int64_t k = 0; k < 8; ++k) ASSERT_TRUE(table.load(k).ok()) << k;
  ASSERT_TRUE(table.load(3).ok());  // resident: nothing happens
  SlotStats st = table.stats();
  EXPECT_EQ(st.loads, 8u);
  EXPECT_EQ(st.misses, 8u);
  EXPECT_EQ(st.prefetchLoads, 0u);
  EXPECT_EQ(st.slotsUsed, 8u);
  const int32_t s = seg->pinIfReady(3, *client);
  ASSERT_GE(s, 0);
  EXPECT_EQ(seg->data(uint32_t(s))[kInterior - 1], pattern(3, kInterior - 1));
  seg->unpin(s, *client);
  for (uint32_t i = 0; i < seg->slots(); ++i) EXPECT_EQ(seg->slot(i).pins[0].load(), 0u) << "slot " << i << ": a server pin";
  // The share is still whole: a quarter of 16 slots takes 4 bricks ahead.
  for (int64_t k = 20; k < 24; ++k) EXPECT_TRUE(*table.prefetch(k, 0.25)) << k;
  EXPECT_FALSE(table.load(kKeys).ok()) << "a key outside the segment";
  table.detach(*client);
}

TEST(SlotTablePrefetch, CoarseBricksOutliveFineOnesOfTheSameRecency) {
  auto layout = segmentLayout(16 * 4096, kBytes, kKeys);
  ASSERT_TRUE(layout.ok());
  auto seg = Segment::create("/brickray-retention-" + std::to_string(getpid()), *layout);
  ASSERT_TRUE(seg.ok()) << seg.error().toString();
  LevelledLoader loader;
  SlotTable table(*seg, loader, std::chrono::milliseconds(2000));
  auto client = table.attach(4343);
  ASSERT_TRUE(client.ok());
  // 8 coarse (keys 100…107) and 8 fine (0…7) bricks fill the 16 slots, then 8 more fine ones
  // (8…15) need room: the fine ones go, every coarse one stays.
  auto use = [&](int64_t k) {
    auto s = table.acquire(k, *client);
    ASSERT_TRUE(s.ok()) << s.error().toString();
    seg->unpin(*s, *client);
  };
  for (int64_t k = 0; k < 8; ++k) {
    use(100 + k);
    use(k);
  }
  for (int64_t k = 8; k < 16; ++k) use(k);
  for (int64_t k = 0; k < 8; ++k) EXPECT_GE(seg->directory(100 + k).load(), 0) << "coarse brick " << 100 + k;
  int fineLeft = 0;
  for (int64_t k = 0; k < 8; ++k) fineLeft += seg->directory(k).load() >= 0 ? 1 : 0;
  EXPECT_EQ(fineLeft, 0);
  table.detach(*client);
}

}  // namespace
