#include "master/cli/client_command.h"

#include <algorithm>
#include <chrono>
#include <cstring>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "common/secret_file.h"
#include "common/camera.h"
#include "common/image_io.h"
#include "common/scene.h"
#include "common/tile_planes.h"
#include "master/master_client.h"
#include "proto/grpc_util.h"

namespace brickray::cli {
namespace {

using Clock = std::chrono::steady_clock;
using master::ClientFrame;
using master::FrameEncoding;

int fail(const std::string& message) {
  std::fprintf(stderr, "brickray client: error: %s\n", message.c_str());
  return 1;
}

// "A:B" or "A:B:S": time steps A, A+S, ... below B.
bool parseRange(const std::string& text, int64_t& a, int64_t& b, int64_t& s) {
  s = 1;
  char c1 = 0, c2 = 0;
  std::istringstream in(text);
  if (!(in >> a >> c1 >> b) || c1 != ':') return false;
  if (in >> c2) {
    if (c2 != ':' || !(in >> s)) return false;
  }
  std::string rest;
  if (in >> rest) return false;
  return a >= 0 && b > a && s > 0;
}

struct FrameJob {
  std::string file;  // without extension
  master::ViewChange view;
};

struct Totals {
  std::vector<double> latencyMs;
  std::vector<double> progressMs;  // progressive frames: latency of each request's first frame
  uint64_t progressive = 0, superseded = 0;
  double renderMs = 0, encodeMs = 0, workerMs = 0;
  uint64_t tiles = 0, reissued = 0, hits = 0, misses = 0, peerBytes = 0, storeBytes = 0, bytes = 0, prefetchLoads = 0, prefetchUsed = 0;
  double peerWaitMs = 0;
  std::string quality;  // the last render.quality choice printed
  double wallSeconds = 0;
};

Status writeFrame(const ClientFrame& f, const std::string& base, bool exr) {
  if (f.encoding == FrameEncoding::kRawZstd) {
    Image image(f.width, f.height);
    if (auto st = decodePlanes(f.image.data(), f.image.size(), PixelRect{0, 0, f.width, f.height}, f.hasValue, image);
        !st)
      return st;
    if (auto st = writePng(image, base + ".png"); !st) return st;
    if (exr)
      if (auto st = writeExr(image, base + ".exr"); !st) return st;
    return okStatus();
  }
  const std::string path = base + (f.encoding == FrameEncoding::kJpeg ? ".jpg" : ".png");
  std::ofstream out(path, std::ios::binary);
  out.write(f.image.data(), std::streamsize(f.image.size()));
  out.close();
  if (!out) return Error{ErrorCode::kInternal, "cannot write '" + path + "'"};
  return okStatus();
}

// Streams `jobs` through the session, keeping `depth` requests out, and writes each frame.
// ", levels 0: 12.0% 1: 88.0% of samples, bricks 0: 310 1: 96" (empty for one level).
std::string levelSummary(const master::ClientFrameStats& s) {
  const bool samples = !s.levelSamples.empty() && std::any_of(s.levelSamples.begin(), s.levelSamples.end(), [](uint64_t v) { return v > 0; });
  const std::vector<uint64_t>& v = samples ? s.levelSamples : s.levelHits;
  if (v.size() < 2 && s.levelBricks.size() < 2) return "";
  uint64_t all = 0;
  for (uint64_t x : v) all += x;
  std::string out = ", levels";
  char buf[48];
  for (size_t k = 0; k < v.size(); ++k) {
    std::snprintf(buf, sizeof buf, " %zu: %.1f%%", k, all > 0 ? 100.0 * double(v[k]) / double(all) : 0.0);
    out += buf;
  }
  out += samples ? " of samples" : " of hits";
  out += ", bricks";
  for (size_t k = 0; k < s.levelBricks.size(); ++k) out += " " + std::to_string(k) + ": " + std::to_string(s.levelBricks[k]);
  return out;
}

Status runSequence(master::MasterSession& session, const std::vector<FrameJob>& jobs, int depth,
                   const ClientArgs& a, const std::string& label, Totals& t, nlohmann::json& summary) {
  std::map<uint64_t, Clock::time_point> sent;
  size_t next = 0;
  auto send = [&]() -> Status {
    const FrameJob& j = jobs[next];
    if (auto v = session.updateView(j.view); !v) return v.error();
    sent[next] = Clock::now();
    if (auto st = session.requestFrame(next); !st) return st;
    ++next;
    return okStatus();
  };
  const auto start = Clock::now();
  while (next < jobs.size() && next < size_t(depth))
    if (auto st = send(); !st) return st;
  // Progressive frames (render.lod.wait resident): the last one per request, written in its
  // place when the request's exact pass is superseded.
  std::map<uint64_t, ClientFrame> shown;
  for (size_t done = 0; done < jobs.size();) {
    auto f = session.nextFrame(std::chrono::milliseconds(a.frameTimeoutMs));
    if (!f) return f.error();
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - sent[f->requestId]).count();
    if (f->requestId >= jobs.size()) return Error{ErrorCode::kInternal, "the master answered an unknown request"};
    if (f->refining) {
      if (!shown.count(f->requestId)) t.progressMs.push_back(ms);
      ++t.progressive;
      std::printf("%s frame %3llu: %7.1f ms latency, progressive: %.1f%% of rays at their level of detail\n",
                  label.c_str(), (unsigned long long)f->requestId, ms, 100.0 * f->stats.completeness);
      std::fflush(stdout);
      summary["frames"].push_back({{"sequence", label}, {"frame", f->requestId}, {"latencyMs", ms},
                                   {"progressive", true}, {"completeness", f->stats.completeness},
                                   {"renderMs", f->stats.renderMs}});
      shown[f->requestId] = std::move(f).value();
      continue;
    }
    if (f->superseded) {
      auto it = shown.find(f->requestId);
      if (it == shown.end()) return Error{ErrorCode::kInternal, "the master superseded a request it had shown nothing for"};
      ++t.superseded;
      f = std::move(it->second);
      f->superseded = true;
    }
    shown.erase(f->requestId);
    ++done;
    if (next < jobs.size())
      if (auto st = send(); !st) return st;
    if (!a.discard)
      if (auto st = writeFrame(*f, (std::filesystem::path(a.outDir) / jobs[f->requestId].file).string(), a.exr); !st)
        return st;
    const auto& s = f->stats;
    // render.quality.target: what the master chose, when it changes.
    if (s.quality != t.quality) {
      if (!s.quality.empty()) std::printf("%s quality: %s\n", label.c_str(), s.quality.c_str());
      t.quality = s.quality;
    }
    t.latencyMs.push_back(ms);
    t.renderMs += s.renderMs;
    t.encodeMs += s.encodeMs;
    t.workerMs += s.workerMs;
    t.tiles += s.tiles;
    t.reissued += s.tilesReissued;
    t.hits += s.brickHits;
    t.misses += s.brickMisses;
    t.peerBytes += s.peerBytes;
    t.peerWaitMs += s.peerWaitMs;
    t.storeBytes += s.storeBytes;
    t.prefetchLoads += s.prefetchLoads;
    t.prefetchUsed += s.prefetchUsed;
    t.bytes += f->image.size();
    const double hitPct = s.brickHits + s.brickMisses > 0 ? 100.0 * double(s.brickHits) / double(s.brickHits + s.brickMisses) : 100.0;
    std::string lod = levelSummary(s);
    if (s.prefetchLoads || s.prefetchUsed)
      lod += ", prefetch " + std::to_string(s.prefetchLoads) + " loaded ahead, " + std::to_string(s.prefetchUsed) + " used";
    // A tile that kept the frame waiting (a worker cut off or slow): say which.
    if (s.slowestTileMs > 1000.0) {
      char buf[160];
      std::snprintf(buf, sizeof buf, "; waited %.1f s for tile %d from worker %s", s.slowestTileMs / 1000.0,
                    s.slowestTile, s.slowestTileWorker.c_str());
      lod += buf;
    }
    if (f->superseded) {
      char buf[96];
      std::snprintf(buf, sizeof buf, ", superseded: the progressive frame at %.1f%% stands", 100.0 * s.completeness);
      lod += buf;
    }
    std::printf("%s frame %3llu: %7.1f ms latency (render %.1f, encode %.1f), %u tiles on %u worker(s)%s, "
                "bricks %.3f%% hits, %.2f MB peer (waited %.1f ms), %.2f MB store%s%s%s\n",
                label.c_str(), (unsigned long long)f->requestId, ms, s.renderMs, s.encodeMs, s.tiles, s.workers,
                s.tilesReissued ? (", " + std::to_string(s.tilesReissued) + " re-issued").c_str() : "", hitPct,
                double(s.peerBytes) / 1e6, s.peerWaitMs, double(s.storeBytes) / 1e6, lod.c_str(), a.discard ? "" : " -> ",
                a.discard ? "" : jobs[f->requestId].file.c_str());
    std::fflush(stdout);
    summary["frames"].push_back({{"sequence", label},         {"frame", f->requestId},
                                 {"file", jobs[f->requestId].file}, {"latencyMs", ms},
                                 {"renderMs", s.renderMs},     {"encodeMs", s.encodeMs},
                                 {"workerMs", s.workerMs},     {"tiles", s.tiles},
                                 {"tilesReissued", s.tilesReissued}, {"workers", s.workers},
                                 {"brickHits", s.brickHits},   {"brickMisses", s.brickMisses},
                                 {"peerBytes", s.peerBytes},   {"peerWaitMs", s.peerWaitMs},
                                 {"slowestTileMs", s.slowestTileMs}, {"slowestTileWorker", s.slowestTileWorker},
                                 {"storeBytes", s.storeBytes},
                                 {"bytes", f->image.size()},
                                 {"levelSamples", s.levelSamples}, {"levelHits", s.levelHits},
                                 {"levelBricks", s.levelBricks}, {"prefetchLoads", s.prefetchLoads},
                                 {"prefetchUsed", s.prefetchUsed}, {"completeness", s.completeness},
                                 {"superseded", f->superseded}, {"quality", s.quality}});
  }
  t.wallSeconds += std::chrono::duration<double>(Clock::now() - start).count();
  return okStatus();
}

void printTotals(const std::string& label, const Totals& t) {
  if (t.latencyMs.empty()) return;
  std::vector<double> l = t.latencyMs;
  std::sort(l.begin(), l.end());
  const double n = double(l.size());
  std::printf("%s: %zu frame(s) in %.2f s, %.2f fps, latency median %.1f ms (min %.1f, max %.1f), render %.1f ms, "
              "encode %.1f ms per frame; bricks moved between nodes %.2f MB (%.2f MB per frame, loads waited %.1f ms "
              "per frame for them), read from the store %.2f MB, %.3f%% shared-memory hits; %llu tile(s) re-issued\n",
              label.c_str(), l.size(), t.wallSeconds, n / t.wallSeconds, l[l.size() / 2], l.front(), l.back(),
              t.renderMs / n, t.encodeMs / n, double(t.peerBytes) / 1e6, double(t.peerBytes) / 1e6 / n, t.peerWaitMs / n,
              double(t.storeBytes) / 1e6,
              t.hits + t.misses > 0 ? 100.0 * double(t.hits) / double(t.hits + t.misses) : 100.0,
              (unsigned long long)t.reissued);
  if (!t.progressMs.empty()) {
    std::vector<double> p = t.progressMs;
    std::sort(p.begin(), p.end());
    std::printf("%s: progressive frames: %llu, first of a request after %.1f ms median (min %.1f, max %.1f); %llu "
                "request(s) superseded before their exact frame\n",
                label.c_str(), (unsigned long long)t.progressive, p[p.size() / 2], p.front(), p.back(),
                (unsigned long long)t.superseded);
  }
  if (t.prefetchLoads || t.prefetchUsed)
    std::printf("%s: prefetch: %llu brick(s) loaded ahead during these frames; %llu prefetch hit(s) (bricks loaded "
                "ahead, then read by a worker; a few may have been loaded before the first frame)\n",
                label.c_str(), (unsigned long long)t.prefetchLoads, (unsigned long long)t.prefetchUsed);
}

}  // namespace

// The token of --token-file, else $BRICKRAY_TOKEN, else none; and the TLS CA.
Result<std::unique_ptr<master::MasterClient>> connectMaster(const std::string& address, const std::string& tokenFile,
                                                            const std::string& tlsCa, int connectTimeoutMs) {
  if (!tlsCa.empty())
    if (Status st = useTlsCa(tlsCa); !st) return st.error();
  auto client = master::MasterClient::connect(address, std::chrono::milliseconds(connectTimeoutMs));
  if (!client) return client.error();
  if (!tokenFile.empty()) {
    auto token = readSecretFile(tokenFile, "--token-file");
    if (!token) return token.error();
    (*client)->setToken(*token);
  } else if (const char* t = std::getenv("BRICKRAY_TOKEN"); t && *t) {
    (*client)->setToken(t);
  }
  return client;
}

int runStatus(const StatusArgs& a) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(a.timeoutMs);
  auto client = connectMaster(a.master, a.tokenFile, a.tlsCa, a.timeoutMs);
  if (!client) return fail(client.error().message);
  for (;;) {
    auto st = (*client)->status();
    if (!st) return fail(st.error().message);
    if (int(st->workers.size()) >= a.waitWorkers) {
      nlohmann::json j = {{"master", a.master}, {"sessions", st->sessions}, {"framesRendered", st->framesRendered}};
      j["workers"] = nlohmann::json::array();
      for (const auto& w : st->workers)
        j["workers"].push_back({{"name", w.name}, {"node", w.node}, {"capacity", w.capacity}, {"tilesDone", w.tilesDone}});
      std::printf("%s\n", j.dump().c_str());
      return 0;
    }
    if (std::chrono::steady_clock::now() >= end)
      return fail("--wait-workers " + std::to_string(a.waitWorkers) + ": " + std::to_string(st->workers.size()) +
                  " worker(s) registered with the master at " + a.master + " after " + std::to_string(a.timeoutMs) +
                  " ms");
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
  }
}

int runClient(const ClientArgs& a) {
  std::ifstream in(a.scene);
  if (!in) return fail("cannot read scene '" + a.scene + "'");
  std::stringstream text;
  text << in.rdbuf();
  auto scene = loadScene(a.scene);  // the orbit's camera and the default time step
  if (!scene) return fail(scene.error().message);
  int64_t t0 = 0, t1 = 0, ts = 1;
  if (!a.timesteps.empty() && !parseRange(a.timesteps, t0, t1, ts))
    return fail("--timesteps '" + a.timesteps + "': expected A:B or A:B:S with 0 <= A < B and S > 0");
  if (a.orbit == 0 && a.timesteps.empty() && a.frames < 1) return fail("--frames: must be at least 1");
  FrameEncoding encoding = FrameEncoding::kPng;
  if (a.encoding == "jpeg") encoding = FrameEncoding::kJpeg;
  if (a.encoding == "raw") encoding = FrameEncoding::kRawZstd;
  if (a.exr && encoding != FrameEncoding::kRawZstd) return fail("--exr needs --encoding raw (float pixels)");

  auto client = connectMaster(a.master, a.tokenFile, a.tlsCa, a.connectTimeoutMs);
  if (!client) return fail(client.error().message);
  auto datasets = (*client)->listDatasets();
  if (!datasets) return fail(datasets.error().message);
  std::string dataset = a.dataset;
  if (dataset.empty()) {
    // The master's only dataset, or the one named like the scene's volume.
    std::string stem = std::filesystem::path(scene->volumePath).filename().string();
    for (const char* ext : {".zarr", ".gz", ".nii", ".nhdr", ".nrrd", ".raw"})
      if (stem.size() > std::strlen(ext) && stem.compare(stem.size() - std::strlen(ext), std::string::npos, ext) == 0)
        stem.resize(stem.size() - std::strlen(ext));
    for (const auto& d : *datasets)
      if (d.name == stem) dataset = d.name;
    if (dataset.empty() && datasets->size() == 1) dataset = datasets->front().name;
    if (dataset.empty()) {
      std::string names;
      for (const auto& d : *datasets) names += " " + d.name;
      return fail("--dataset: the scene's volume '" + scene->volumePath + "' matches none of the master's datasets:" +
                  names);
    }
  }
  std::error_code ec;
  std::filesystem::create_directories(a.outDir, ec);
  if (ec) return fail("-o '" + a.outDir + "': " + ec.message());

  auto session = (*client)->openSession();
  if (!session) return fail(session.error().message);
  // A preset named by path is a file here, on the client: it goes to the master as its content
  // (a server reads no file a client names).
  std::string sceneText = text.str();
  {
    nlohmann::json j = nlohmann::json::parse(sceneText, nullptr, false);
    if (j.is_object() && j.contains("transferFunction") && j["transferFunction"].is_object() &&
        j["transferFunction"].contains("preset") && j["transferFunction"]["preset"].is_string()) {
      std::filesystem::path p = j["transferFunction"]["preset"].get<std::string>();
      if (p.is_relative()) p = std::filesystem::path(a.scene).parent_path() / p;
      std::ifstream pf(p);
      std::stringstream content;
      content << pf.rdbuf();
      const nlohmann::json preset = nlohmann::json::parse(content.str(), nullptr, false);
      if (!pf || preset.is_discarded())
        return fail("scene '" + a.scene + "': transferFunction.preset: cannot read '" + p.string() + "' as JSON");
      j["transferFunction"]["preset"] = preset;
      sceneText = j.dump();
    }
  }
  if (auto v = (*session)->updateScene(dataset, sceneText); !v) return fail("scene '" + a.scene + "': " + v.error().message);
  if (auto st = (*session)->setQuality(encoding, a.jpegQuality); !st) return fail(st.error().message);
  std::printf("client: master %s, dataset %s, %dx%d %s, %s frames to %s\n", a.master.c_str(), dataset.c_str(),
              scene->width, scene->height, renderModeName(scene->mode), a.encoding.c_str(), a.outDir.c_str());

  const std::string summaryPath = (std::filesystem::path(a.outDir) / "summary.json").string();
  nlohmann::json summary = {{"master", a.master}, {"dataset", dataset}, {"frames", nlohmann::json::array()}};
  // Written at the end, or with the frames so far when a sequence fails.
  auto writeSummary = [&]() -> Status {
    std::ofstream out(summaryPath);
    out << summary.dump(2) << "\n";
    out.close();
    if (!out) return Error{ErrorCode::kInternal, "cannot write '" + summaryPath + "'"};
    return okStatus();
  };
  auto viewOf = [&](const CameraDesc& c, int64_t t) {
    master::ViewChange v;
    v.eye = c.eye;
    v.lookAt = c.lookAt;
    v.up = c.up;
    v.timestep = t;
    return v;
  };
  std::vector<std::pair<std::string, std::vector<FrameJob>>> sequences;
  char name[64];
  if (a.orbit > 0) {
    std::vector<FrameJob> jobs;
    for (int i = 0; i < a.orbit; ++i) {
      std::snprintf(name, sizeof name, "orbit_%03d", i);
      jobs.push_back({name, viewOf(orbitCamera(scene->camera, i, a.orbit), scene->timestep)});
    }
    sequences.emplace_back("orbit", std::move(jobs));
  }
  if (!a.timesteps.empty()) {
    std::vector<FrameJob> jobs;
    for (int64_t t = t0; t < t1; t += ts) {
      std::snprintf(name, sizeof name, "time_%03lld", (long long)t);
      jobs.push_back({name, viewOf(scene->camera, t)});
    }
    sequences.emplace_back("time", std::move(jobs));
  }
  if (sequences.empty()) {
    std::vector<FrameJob> jobs;
    for (int i = 0; i < a.frames; ++i) {
      std::snprintf(name, sizeof name, "frame_%03d", i);
      jobs.push_back({name, viewOf(scene->camera, scene->timestep)});
    }
    sequences.emplace_back("frames", std::move(jobs));
  }
  for (auto& [label, jobs] : sequences) {
    Totals t;
    Status st = runSequence(**session, jobs, a.pipeline, a, label, t, summary);
    if (!st) {
      if (auto w = writeSummary(); !w) std::fprintf(stderr, "brickray client: %s\n", w.error().message.c_str());
      return fail(st.error().message);
    }
    printTotals(label, t);
  }
  if (auto st = writeSummary(); !st) return fail(st.error().message);
  (*session)->close();
  std::printf("client: wrote %s\n", summaryPath.c_str());
  return 0;
}

std::vector<Command> addClientCommands(CLI::App& app) {
  auto args = std::make_shared<ClientArgs>();
  ClientArgs& ca = *args;
  CLI::App* clientCmd = app.add_subcommand(
      "client", "Stream frames of a scene from a running cluster (brickray-master): an orbit and/or a time series; "
                "writes DIR/orbit_NNN.png, DIR/time_NNN.png, DIR/summary.json and prints latency, fps and brick traffic");
  clientCmd->add_option("--master", ca.master, "Master host:port (as printed by 'brickray cluster up')")->required();
  clientCmd->add_option("--token-file", ca.tokenFile,
                        "File (mode 0600) with the master's client token (brickray cluster up writes RUN/token); "
                        "default: $BRICKRAY_TOKEN");
  clientCmd->add_option("--tls-ca", ca.tlsCa,
                        "PEM CA certificate the master's certificate must be signed by (TLS; brickray cluster up "
                        "--tls writes RUN/tls/ca.pem); without it the connection is plain");
  clientCmd->add_option("scene", ca.scene, "Scene JSON file (volume.path names the dataset; see --dataset)")->required();
  clientCmd->add_option("--dataset", ca.dataset,
                        "Dataset name (default: the master's only dataset, or the one named like volume.path)");
  clientCmd->add_option("--orbit", ca.orbit, "Stream N frames orbiting lookAt about up (the views of render --orbit)")
      ->check(CLI::Range(1, 100000));
  clientCmd->add_option("--timesteps", ca.timesteps, "Stream time steps A, A+S, ... below B (A:B or A:B:S)");
  clientCmd->add_option("--frames", ca.frames, "Without --orbit/--timesteps: stream the scene's view N times")
      ->check(CLI::Range(1, 100000))
      ->capture_default_str();
  clientCmd->add_option("-o,--output", ca.outDir, "Folder for the frames and summary.json")->capture_default_str();
  clientCmd->add_option("--encoding", ca.encoding, "Frame encoding: png (8-bit sRGB), jpeg, or raw (float RGBA+Z, zstd)")
      ->check(CLI::IsMember({"png", "jpeg", "raw"}))
      ->capture_default_str();
  clientCmd->add_option("--jpeg-quality", ca.jpegQuality, "JPEG quality")->check(CLI::Range(1, 100))->capture_default_str();
  clientCmd->add_flag("--exr", ca.exr, "With --encoding raw: also write linear float EXRs");
  clientCmd->add_flag("--discard", ca.discard, "Receive the frames but write none of them (benchmarks); summary.json still");
  clientCmd->add_option("--pipeline", ca.pipeline, "Frame requests kept in flight (1: one at a time)")
      ->check(CLI::Range(1, 2))
      ->capture_default_str();
  clientCmd->add_option("--connect-timeout-ms", ca.connectTimeoutMs, "Give up when the master cannot be reached within this")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();
  clientCmd->add_option("--frame-timeout-ms", ca.frameTimeoutMs, "Give up when a frame takes longer than this")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();

  auto status = std::make_shared<StatusArgs>();
  StatusArgs& sa = *status;
  CLI::App* statusCmd = app.add_subcommand(
      "status", "Print a running master's workers and sessions as JSON (with --wait-workers N, once N are registered)");
  statusCmd->add_option("--master", sa.master, "Master host:port (its client port)")->required();
  statusCmd->add_option("--token-file", sa.tokenFile, "File (mode 0600) with the master's client token; default: $BRICKRAY_TOKEN");
  statusCmd->add_option("--tls-ca", sa.tlsCa, "PEM CA certificate the master's certificate must be signed by (TLS)");
  statusCmd->add_option("--wait-workers", sa.waitWorkers, "Wait until this many workers are registered")
      ->check(CLI::Range(0, 100000));
  statusCmd->add_option("--timeout-ms", sa.timeoutMs, "Give up after this long (exit 1)")
      ->check(CLI::Range(1, 86400000))
      ->capture_default_str();

  return {Command{clientCmd, [args] { return runClient(*args); }},
          Command{statusCmd, [status] { return runStatus(*status); }}};
}

}  // namespace brickray::cli
