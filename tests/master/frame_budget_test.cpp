// The master's frame memory and a session's pixel rate (master/frame_budget.h).
#include <gtest/gtest.h>

#include "master/frame_budget.h"

namespace {

using namespace brickray;
using namespace brickray::master;
using namespace std::chrono_literals;

TEST(FrameBudget, HoldsBytesUntilTheLastCopyOfAHoldGoesAndNamesItsOption) {
  // A 100x100 frame: 5 float planes = 200 000 bytes; progressive frames twice that.
  FrameBudget b(500000, "this session's frame memory (--session-memory-mb)");
  auto first = b.reserve(100, 100, false);
  ASSERT_TRUE(first.ok());
  auto second = b.reserve(100, 100, false);
  ASSERT_TRUE(second.ok());
  auto third = b.reserve(100, 100, false);
  ASSERT_FALSE(third.ok());
  EXPECT_EQ(third.error().code, ErrorCode::kResourceExhausted);
  EXPECT_NE(third.error().message.find("--session-memory-mb"), std::string::npos) << third.error().message;
  EXPECT_NE(third.error().message.find("a 100x100 frame needs 0.2 MB"), std::string::npos) << third.error().message;
  auto copy = *first;
  first = Error{};
  EXPECT_FALSE(b.reserve(100, 100, false).ok()) << "a copy of the hold still holds the bytes";
  copy.reset();
  EXPECT_TRUE(b.reserve(100, 100, false).ok());
  EXPECT_FALSE(b.reserve(100, 100, true).ok()) << "a progressive frame needs twice the bytes";
}

TEST(PixelRate, RefillsAtItsRateUpToOneSecondsWorth) {
  const PixelRate::Clock::time_point t0{};
  PixelRate r(1000);  // 1000 pixels a second, a full bucket to begin with
  EXPECT_TRUE(r.take(600, t0));
  EXPECT_TRUE(r.take(400, t0));
  EXPECT_FALSE(r.take(1, t0)) << "the second's pixels are used";
  EXPECT_FALSE(r.take(200, t0 + 100ms)) << "0.1 s gives 100 pixels back, not 200";
  EXPECT_TRUE(r.take(200, t0 + 200ms));
  EXPECT_TRUE(r.take(1000, t0 + 10s)) << "refilled";
  EXPECT_FALSE(r.take(1, t0 + 10s)) << "but never beyond one second's worth";
  // A frame larger than a second's worth starts from a full bucket and leaves it in debt.
  PixelRate big(1000);
  EXPECT_TRUE(big.take(5000, t0));
  EXPECT_FALSE(big.take(1, t0 + 3s)) << "4000 pixels of debt take 4 s to repay";
  EXPECT_FALSE(big.take(5000, t0 + 4500ms)) << "half full is not full";
  EXPECT_TRUE(big.take(5000, t0 + 5s));
  PixelRate unlimited(0);
  for (int i = 0; i < 100; ++i) EXPECT_TRUE(unlimited.take(uint64_t(1) << 40, t0));
}

}  // namespace
