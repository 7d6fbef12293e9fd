#include "worker/tile_worker.h"

#include <grpcpp/grpcpp.h>

#include "master.grpc.pb.h"

#include <tbb/global_control.h>
#include <tbb/task_arena.h>
#include <unistd.h>

#include <condition_variable>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <thread>

#include "common/scene.h"
#include "common/tile_planes.h"
#include "proto/grpc_util.h"
#include "worker/render/renderer.h"

namespace brickray::worker {
namespace {

namespace pb = ::brickray::v1;
using Clock = std::chrono::steady_clock;

// One frame as the worker renders it: its renderer and the full-size image its tiles are
// written into (each tile's pixels once), shared by the tasks of the frame.
struct FrameState {
  int tile = 64;
  std::optional<render::FrameRenderer> renderer;
  std::string error;  // the frame could not be set up: every tile fails with this
  Image image;
  // Distinct bricks per level this worker read for the frame, as reported with its tiles so
  // far: each tile reports what was added since (the sum over a worker's tiles is its
  // working set, while frames do not overlap on the worker).
  std::mutex touchMutex;
  int64_t timestep = 0;
  int64_t touchesReported[render::RenderStats::kLevels] = {};
};

}  // namespace

struct TileWorker::Impl {
  TileWorkerOptions options;
  render::BrickSource& source;
  render::RenderCache cache;  // selectors and the transfer function, across frames
  std::atomic<bool> stopping{false};
  std::atomic<bool> leaving{false};  // the brick source is gone: do not report tiles
  std::atomic<uint64_t> tiles{0};
  std::mutex contextMutex;
  grpc::ClientContext* context = nullptr;

  Impl(TileWorkerOptions o, render::BrickSource& s) : options(std::move(o)), source(s) {}

  std::shared_ptr<FrameState> setUp(const pb::FrameSpec& spec) {
    auto fs = std::make_shared<FrameState>();
    fs->tile = spec.tile();
    auto scene = parseScene(spec.scene(), "", SceneFiles::kNone);  // the master's JSON: no file of a client
    if (!scene) {
      fs->error = scene.error().message;
      return fs;
    }
    render::FrameOptions fopt;
    fopt.tileSize = spec.tile();
    fopt.cache = &cache;
    auto fr = render::FrameRenderer::create(*scene, source, fopt);
    if (!fr) {
      fs->error = fr.error().message;
      return fs;
    }
    fs->renderer.emplace(std::move(fr).value());
    fs->image = fs->renderer->makeImage();
    render::resetBrickTouches(source);
    fs->timestep = scene->timestep;
    return fs;
  }

  // One stream with the master, until it ends. True when it got as far as the first message.
  bool session(tbb::task_arena& arena, const std::function<void(const std::string&)>& onConnected) {
    auto stub = pb::Tiles::NewStub(makeChannel(options.master));
    grpc::ClientContext ctx;
    addCredentials(ctx, options.secret);
    {
      std::lock_guard<std::mutex> lock(contextMutex);
      if (stopping || leaving) return false;
      context = &ctx;
    }
    auto stream = stub->Work(&ctx);
    std::mutex writeMutex;
    pb::WorkerMessage hello;
    hello.mutable_hello()->set_name(options.name);
    hello.mutable_hello()->set_node(options.node);
    hello.mutable_hello()->set_threads(options.threads);
    hello.mutable_hello()->set_capacity(options.capacity);
    bool connected = false;
    std::map<uint64_t, std::shared_ptr<FrameState>> frames;
    // Tiles in flight on the arena; the stream outlives them (waited for below).
    std::mutex doneMutex;
    std::condition_variable doneCv;
    int inFlight = 0;
    if (stream->Write(hello)) {
      pb::MasterMessage m;
      while (stream->Read(&m)) {
        if (!connected) {
          connected = true;
          onConnected(ctx.peer());
        }
        switch (m.kind_case()) {
          case pb::MasterMessage::kFrame:
            frames[m.frame().frame()] = setUp(m.frame());
            break;
          case pb::MasterMessage::kWelcome:
            break;
          case pb::MasterMessage::kForget:
            frames.erase(m.forget());
            break;
          case pb::MasterMessage::kTask: {
            const uint64_t f = m.task().frame();
            const int tile = m.task().tile();
            const PixelRect given{m.task().x(), m.task().y(), m.task().width(), m.task().height()};
            const bool exact = m.task().exact();
            auto it = frames.find(f);
            std::shared_ptr<FrameState> fs = it == frames.end() ? nullptr : it->second;
            {
              std::lock_guard<std::mutex> lock(doneMutex);
              ++inFlight;
            }
            // enqueue, not spawn: this thread is outside the arena and every slot is for the
            // render threads, which take tiles in arrival order.
            arena.enqueue([this, fs, f, tile, given, exact, &stream, &writeMutex, &doneMutex, &doneCv, &inFlight] {
              pb::WorkerMessage out;
              renderTile(fs, f, tile, given, exact, *out.mutable_result());
              // A tile that failed because the DataServer went away is not this tile's fault:
              // the worker leaves, and the master gives the tile to another.
              if (!out.result().error().empty() && options.sourceAlive && !options.sourceAlive()) leave();
              if (!leaving) {
                std::lock_guard<std::mutex> lock(writeMutex);
                stream->Write(out);
              }
              ++tiles;
              std::lock_guard<std::mutex> lock(doneMutex);
              --inFlight;
              doneCv.notify_all();
            });
            break;
          }
          default:
            break;
        }
      }
    }
    {
      std::unique_lock<std::mutex> lock(doneMutex);
      doneCv.wait(lock, [&] { return inFlight == 0; });
    }
    {
      std::lock_guard<std::mutex> lock(contextMutex);
      context = nullptr;
    }
    const grpc::Status st = stream->Finish();
    refusal = st.error_code() == grpc::StatusCode::UNAUTHENTICATED ? st.error_message() : "";
    return connected;
  }
  std::string refusal;  // the master's reason when it refused this worker (UNAUTHENTICATED)

  void leave() {
    std::lock_guard<std::mutex> lock(contextMutex);
    leaving = true;
    if (context) context->TryCancel();
  }

  void renderTile(const std::shared_ptr<FrameState>& fs, uint64_t f, int tile, const PixelRect& given, bool exact,
                  pb::TileResult& r) {
    r.set_frame(f);
    r.set_tile(tile);
    if (!fs) {
      r.set_error("frame " + std::to_string(f) + " was never specified to this worker");
      return;
    }
    if (!fs->renderer) {
      r.set_error(fs->error);
      return;
    }
    const render::FrameRenderer& fr = *fs->renderer;
    if (tile < 0 || tile >= fr.tileCount()) {
      r.set_error("tile " + std::to_string(tile) + " is outside the frame's " + std::to_string(fr.tileCount()) + " tiles");
      return;
    }
    // The master's rectangle must be the renderer's tile (both use tileRect; a master of
    // another build could disagree, and its frame would then be composed wrongly).
    const PixelRect rect = tileRect(fr.width(), fr.height(), fs->tile, tile);
    if (given.x != rect.x || given.y != rect.y || given.width != rect.width || given.height != rect.height) {
      r.set_error("tile " + std::to_string(tile) + ": the master's rectangle " + toString(given) +
                  " is not the renderer's " + toString(rect));
      return;
    }
    const auto t0 = Clock::now();
    const uint64_t failuresBefore = source.failureCount();
    render::RenderStats stats;
    fr.renderTile(tile, fs->image, stats, exact);
    // The bricks this tile read for the first time in the frame: the next time step's at the
    // same places and levels are loaded ahead while the frame goes on (playback).
    if (options.prefetch && fs->timestep + 1 < source.info().timesteps) source.prefetchStep(fs->timestep + 1);
    // A brick failed while this tile rendered (maybe in another tile's thread: then the tile
    // is re-issued needlessly, which costs time but never a wrong pixel).
    if (source.failureCount() != failuresBefore) {
      r.set_error(source.lastError().message);
      return;
    }
    auto bytes = encodePlanes(fs->image, rect, options.tileZstdLevel);
    if (!bytes) {
      r.set_error(bytes.error().message);
      return;
    }
    r.set_pixels(bytes->data(), bytes->size());
    r.set_has_value(fr.hasValueChannel());
    r.set_render_ms(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    r.set_rays(uint64_t(stats.raysCast));
    r.set_samples(uint64_t(stats.samplesTaken));
    r.set_rays_coarsened(uint64_t(stats.raysCoarsened));
    const int levels = std::min(fr.lod().levelCount(), render::RenderStats::kLevels);
    if (levels > 1) {
      int64_t now[render::RenderStats::kLevels] = {};
      render::countBrickTouches(source, now, levels);
      std::lock_guard<std::mutex> lock(fs->touchMutex);
      for (int k = 0; k < levels; ++k) {
        r.add_level_samples(uint64_t(stats.levelSamples[k]));
        r.add_level_hits(uint64_t(stats.levelHits[k]));
        r.add_level_bricks(uint64_t(std::max<int64_t>(0, now[k] - fs->touchesReported[k])));
        fs->touchesReported[k] = std::max(fs->touchesReported[k], now[k]);
      }
    }
  }
};

TileWorker::TileWorker(TileWorkerOptions options, render::BrickSource& source)
    : impl_(std::make_unique<Impl>(std::move(options), source)) {}

TileWorker::~TileWorker() = default;

void TileWorker::run(const std::function<void(const std::string&)>& onConnected) {
  const int threads = std::max(1, impl_->options.threads);
  // `threads` render threads besides this one, which only reads the stream: no arena slot is
  // reserved for it (oneTBB otherwise keeps one of `threads` for the caller, and with one
  // thread no task would ever run while the caller waits on the stream).
  tbb::global_control parallelism(tbb::global_control::max_allowed_parallelism, size_t(threads) + 1);
  tbb::task_arena arena(threads, 0);
  auto backoff = impl_->options.minBackoff;
  while (!impl_->stopping && !impl_->leaving) {
    const auto t0 = Clock::now();
    const bool connected = impl_->session(arena, onConnected);
    if (impl_->stopping || impl_->leaving) break;
    // A stream that lived resets the back-off; repeated failures to connect grow it.
    if (connected && Clock::now() - t0 > std::chrono::seconds(1)) backoff = impl_->options.minBackoff;
    const std::string why = !impl_->refusal.empty() ? "refused this worker: " + impl_->refusal
                            : connected                ? "went away"
                                                       : "unreachable";
    std::fprintf(stderr, "worker %s: master %s %s; retrying in %lld ms\n", impl_->options.name.c_str(),
                 impl_->options.master.c_str(), why.c_str(), (long long)backoff.count());
    const auto until = Clock::now() + backoff;
    while (!impl_->stopping && Clock::now() < until) std::this_thread::sleep_for(std::chrono::milliseconds(20));
    backoff = std::min(impl_->options.maxBackoff, backoff * 2);
  }
}

uint64_t TileWorker::tilesRendered() const { return impl_->tiles.load(); }

void TileWorker::leave() { impl_->leave(); }

bool TileWorker::left() const { return impl_->leaving.load(); }

void TileWorker::stop() {
  std::lock_guard<std::mutex> lock(impl_->contextMutex);
  impl_->stopping = true;
  if (impl_->context) impl_->context->TryCancel();
}

}  // namespace brickray::worker
