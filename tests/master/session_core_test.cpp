// SessionCore without any transport: a real MasterCore with in-test workers (threads that pull
// work and answer each tile with pixels that encode the frame's scene version), the session's
// calls made as an adapter makes them, its events read as an adapter reads them.
#include "master/session_core.h"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <nlohmann/json.hpp>
#include <string>
#include <thread>
#include <vector>

#include "common/image.h"
#include "common/zstd_codec.h"

namespace brickray::master {
namespace {

using namespace std::chrono_literals;
using json = nlohmann::json;

DatasetDesc embryo() { return DatasetDesc{"embryo", "/data/stores/embryo.zarr", {256, 256, 256}, 4, "uint8"}; }

const char* kScene = R"({
  "volume": {"path": "ignored.nhdr"},
  "camera": {"eye": [400, -110, 330], "lookAt": [127.5, 127.5, 120], "up": [0, 0, 1], "fovy": 30},
  "image": {"width": 64, "height": 48},
  "render": {"mode": "iso", "iso": {"values": [40], "method": "cardano"}}
})";

SessionOptions optionsFor() {
  SessionOptions o;
  o.datasets = {embryo()};
  o.dataservers = {"10.1.2.3:7001"};
  return o;
}

CoreOptions smallTiles() {
  CoreOptions c;
  c.tile = 32;
  return c;
}

// Workers that answer every tile with red = the frame's scene version / 100 (the version
// travels with each task), so a frame shows which scene it was rendered from. `delay` slows
// every tile down.
class Workers {
 public:
  Workers(MasterCore& core, int n, std::chrono::milliseconds delay = 0ms) : core_(core) {
    for (int i = 0; i < n; ++i) {
      const WorkerId w = core.addWorker("w" + std::to_string(i), 0, 2);
      threads_.emplace_back([this, w, delay] {
        while (auto item = core_.nextWork(w, 20ms)) {
          if (!item->task) continue;
          if (delay.count() > 0) std::this_thread::sleep_for(delay);
          Image img(item->rect.x + item->rect.width, item->rect.y + item->rect.height);
          for (int y = item->rect.y; y < item->rect.y + item->rect.height; ++y)
            for (int x = item->rect.x; x < item->rect.x + item->rect.width; ++x) {
              float* c = img.pixel(x, y);
              c[0] = float(item->sceneVersion) / 100.0f, c[1] = 0.5f, c[2] = 0.25f, c[3] = 1.0f;
              img.depthAt(x, y) = 1.0f;
            }
          auto bytes = encodePlanes(img, item->rect);
          ASSERT_TRUE(bytes.ok());
          core_.tileDone(w, item->task->frame, item->task->tile, std::string(bytes->begin(), bytes->end()), false,
                         TileStats{0.1, 1, 1});
        }
      });
    }
  }
  ~Workers() {
    core_.stop();
    for (auto& t : threads_) t.join();
  }

 private:
  MasterCore& core_;
  std::vector<std::thread> threads_;
};

// next() with a deadline, so a bug fails the test instead of hanging it.
std::optional<SessionEvent> nextWithin(SessionCore& s, std::chrono::seconds limit = 20s) {
  std::optional<SessionEvent> e;
  std::atomic<bool> done{false};
  std::thread t([&] {
    e = s.next();
    done = true;
  });
  const auto end = std::chrono::steady_clock::now() + limit;
  while (!done && std::chrono::steady_clock::now() < end) std::this_thread::sleep_for(1ms);
  if (!done) {
    s.close();  // next() returns
    t.join();
    const SessionCounters c = s.counters();
    ADD_FAILURE() << "no session event within " << limit.count() << " s (requests " << c.requests << ", rendered "
                  << c.framesRendered << ", in the core " << c.rendering << ", waiting " << c.pending << ", unwritten "
                  << c.unwritten << ")";
    return std::nullopt;
  }
  t.join();
  return e;
}

struct Fixture {
  SessionOptions options = optionsFor();
  MasterCore core{smallTiles()};
  FrameBudget budget{uint64_t(1) << 30};
  std::shared_ptr<SessionCore> session = SessionCore::create(core, options, budget, 1);
  ~Fixture() { session->end(); }
};

TEST(SessionCore, AcknowledgesEachChangeAndABadOneNamesItsFieldAndChangesNothing) {
  Fixture f;
  f.session->applyPatch("", kScene);
  auto a = nextWithin(*f.session);
  ASSERT_TRUE(a);
  EXPECT_EQ(a->kind, SessionEvent::Kind::kAck);
  EXPECT_EQ(a->sceneVersion, 1u);
  EXPECT_EQ(a->dataset, "embryo");

  f.session->applyPatch("", R"({"image": {"width": -4}})");
  auto e = nextWithin(*f.session);
  ASSERT_TRUE(e);
  ASSERT_EQ(e->kind, SessionEvent::Kind::kError);
  EXPECT_EQ(e->error.code, ErrorCode::kInvalidArgument);
  EXPECT_NE(e->error.message.find("image.width"), std::string::npos) << e->error.message;
  EXPECT_FALSE(e->frameRequest);
  EXPECT_EQ(f.session->scene().width, 64);

  ViewChange v;
  v.timestep = 3;
  f.session->applyView(v);
  auto b = nextWithin(*f.session);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->kind, SessionEvent::Kind::kAck);
  EXPECT_EQ(b->sceneVersion, 2u);  // the refused patch took no version
  EXPECT_EQ(f.session->scene().timestep, 3);

  auto q = checkQuality(7, 0);
  ASSERT_FALSE(q.ok());
  EXPECT_NE(q.error().message.find("quality.encoding"), std::string::npos);
  q = checkQuality(1, 101);
  ASSERT_FALSE(q.ok());
  EXPECT_NE(q.error().message.find("quality.jpeg_quality"), std::string::npos);
  q = checkQuality(1, 0);
  ASSERT_TRUE(q.ok());
  EXPECT_EQ(q->jpegQuality, 90);
}

TEST(SessionCore, AFrameRequestBeforeAnySceneIsAnErrorForThatRequest) {
  Fixture f;
  f.session->request(17);
  auto e = nextWithin(*f.session);
  ASSERT_TRUE(e);
  ASSERT_EQ(e->kind, SessionEvent::Kind::kError);
  ASSERT_TRUE(e->frameRequest);
  EXPECT_EQ(*e->frameRequest, 17u);
  EXPECT_NE(e->error.message.find("no scene yet"), std::string::npos) << e->error.message;
}

TEST(SessionCore, FramesLeaveInRequestOrderShowingTheSceneVersionOfTheirRequest) {
  Fixture f;
  Workers workers(f.core, 2);
  f.session->applyPatch("", kScene);
  ASSERT_TRUE(nextWithin(*f.session));
  // Three requests, the view changed before each of the last two. Two finished frames wait for
  // a client that has not read them yet (a third would replace the oldest): two out, read, one.
  std::vector<SessionEvent> frames;
  auto readFrames = [&](size_t n) {
    while (frames.size() < n) {
      auto e = nextWithin(*f.session);
      ASSERT_TRUE(e);
      if (e->kind == SessionEvent::Kind::kAck) continue;
      ASSERT_EQ(e->kind, SessionEvent::Kind::kFrame) << e->error.toString();
      frames.push_back(std::move(*e));
      f.session->written(true);
    }
  };
  for (uint64_t id = 1; id <= 3; ++id) {
    if (id > 1) {
      ViewChange v;
      v.eye = Vec3d{400.0 + double(id), -110, 330};
      f.session->applyView(v);
    }
    f.session->request(id);
    if (id >= 2) readFrames(size_t(id));
    if (HasFatalFailure()) return;
  }
  for (size_t i = 0; i < frames.size(); ++i) {
    const SessionEvent& e = frames[i];
    EXPECT_EQ(e.requestId, i + 1);
    EXPECT_EQ(e.sequence, i + 1);
    EXPECT_EQ(e.requestVersion, i + 1);  // version 1 for request 1, then one view change each
    EXPECT_EQ(e.droppedBefore, 0u);
    ASSERT_TRUE(e.output.ok()) << e.output.error().toString();
    ASSERT_EQ(e.output->image.width, 64);
    ASSERT_EQ(e.output->image.height, 48);
    for (int y = 0; y < 48; y += 7)
      for (int x = 0; x < 64; x += 5) ASSERT_EQ(e.output->image.pixel(x, y)[0], float(i + 1) / 100.0f);
    // PNG by default; the bytes decode as an image of the frame's size.
    auto png = encodeImage(*e.output, e.quality, 1);
    ASSERT_TRUE(png.ok());
    ASSERT_GT(png->bytes.size(), 8u);
    EXPECT_EQ(png->bytes[1], 'P');
  }
  const SessionCounters c = f.session->counters();
  EXPECT_EQ(c.requests, 3u);
  EXPECT_EQ(c.framesWritten, 3u);
  EXPECT_EQ(c.dropped, 0u);
}

TEST(SessionCore, AClientThatDoesNotReadGetsTheNewestFrameAndHoldsAFewFramesOfMemory) {
  Fixture f;
  Workers workers(f.core, 1, 1ms);
  f.session->applyPatch("", kScene);
  ASSERT_TRUE(nextWithin(*f.session));
  constexpr uint64_t kRequests = 30;
  for (uint64_t id = 1; id <= kRequests; ++id) {
    ViewChange v;
    v.fovy = 20.0 + double(id) * 0.1;
    f.session->applyView(v);
    f.session->request(id);
  }
  // Let every frame finish while nobody reads: the session holds at most two finished frames,
  // two in the core and one request.
  const auto end = std::chrono::steady_clock::now() + 20s;
  SessionCounters c;
  do {
    std::this_thread::sleep_for(5ms);
    c = f.session->counters();
  } while ((c.rendering > 0 || c.pending) && std::chrono::steady_clock::now() < end);
  EXPECT_EQ(c.rendering, 0u);
  EXPECT_LE(c.unwritten, 2u);
  EXPECT_GT(c.dropped, 0u);
  uint64_t last = 0, frames = 0;
  while (frames < c.unwritten) {
    auto e = nextWithin(*f.session);
    ASSERT_TRUE(e);
    if (e->kind != SessionEvent::Kind::kFrame) continue;
    ASSERT_TRUE(e->output.ok()) << e->output.error().toString();
    EXPECT_GT(e->requestId, last);  // still in request order
    last = e->requestId;
    ++frames;
    f.session->written(true);
  }
  EXPECT_EQ(last, kRequests) << "the newest request must not be the one dropped";
}

TEST(SessionCore, ClosingCancelsFramesInTheCoreAndEndsNext) {
  Fixture f;  // no workers: frames stay in the core
  f.session->applyPatch("", kScene);
  ASSERT_TRUE(nextWithin(*f.session));
  f.session->request(1);
  f.session->request(2);
  EXPECT_EQ(f.session->counters().rendering, 2u);
  f.session->close();
  EXPECT_FALSE(nextWithin(*f.session));
  EXPECT_EQ(f.session->counters().rendering, 0u);
  f.session->request(3);  // after close: ignored
  EXPECT_EQ(f.session->counters().rendering, 0u);
}

TEST(SessionCore, AFrameOverTheSessionsMemoryIsRefusedNamingTheOption) {
  SessionOptions options = optionsFor();
  options.sessionMemory = 1000;  // bytes: less than one 64 x 48 frame
  MasterCore core(smallTiles());
  FrameBudget budget(uint64_t(1) << 30);
  auto s = SessionCore::create(core, options, budget, 1);
  s->applyPatch("", kScene);
  ASSERT_TRUE(nextWithin(*s));
  s->request(5);
  auto e = nextWithin(*s);
  ASSERT_TRUE(e);
  ASSERT_EQ(e->kind, SessionEvent::Kind::kError);
  EXPECT_EQ(e->error.code, ErrorCode::kResourceExhausted);
  EXPECT_NE(e->error.message.find("--session-memory-mb"), std::string::npos) << e->error.message;
  EXPECT_EQ(*e->frameRequest, 5u);
  s->end();
}

TEST(SessionCore, ErrorsNameTheDatasetAndTheNodeNeverTheirPaths) {
  const SessionOptions o = optionsFor();
  const Error e = withoutPaths(
      dataLoss("chunk /data/stores/embryo.zarr/0/c/0/1/2 from 10.1.2.3:7001: checksum mismatch"), o.datasets,
      o.dataservers);
  EXPECT_EQ(e.message, "chunk dataset 'embryo'/0/c/0/1/2 from node 0: checksum mismatch");
}

TEST(SessionRegistry, LimitsSessionsPerClientHostAndInAllNamingEachOption) {
  SessionRegistry r(3, 2);
  ASSERT_TRUE(r.admit("ipv4:10.0.0.1").ok());
  ASSERT_TRUE(r.admit("ipv4:10.0.0.1").ok());
  Status third = r.admit("ipv4:10.0.0.1");
  ASSERT_FALSE(third.ok());
  EXPECT_EQ(third.error().code, ErrorCode::kResourceExhausted);
  EXPECT_NE(third.error().message.find("--max-sessions-per-client"), std::string::npos);
  ASSERT_TRUE(r.admit("ipv4:10.0.0.2").ok());
  Status fourth = r.admit("ipv4:10.0.0.3");
  ASSERT_FALSE(fourth.ok());
  EXPECT_NE(fourth.error().message.find("--max-sessions)"), std::string::npos) << fourth.error().message;
  EXPECT_EQ(r.open(), 3);
  r.leave("ipv4:10.0.0.1");
  EXPECT_TRUE(r.admit("ipv4:10.0.0.3").ok());
  EXPECT_EQ(r.open(), 3);
}

}  // namespace
}  // namespace brickray::master
