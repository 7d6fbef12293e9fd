// The wire messages (proto/master.proto, proto/dataserver.proto) as each receiver handles
// them, with the generated code (brickray_proto) and the library calls the receivers make:
//   0  ClientMessage (a client's Connect stream, at the master): scene patches and view
//      changes applied to a master::SessionScene that holds a valid scene;
//   1  WorkerMessage (a worker's Tiles stream, at the master): a tile's pixels decoded into a
//      16x16 rectangle of a 64x48 frame;
//   2  MasterMessage (the master's stream, at a worker): a frame spec's scene parsed;
//   3  AttachReply (a DataServer's answer, at a worker): each level's zarr.json, then the
//      group's attributes (worker/node/dataserver_brick_source.cpp's order);
//   4  GridReply (at a worker): the grid bytes deserialized;
//   5  the DataServer's requests (Attach, Acquire, Grid, Fetch, Prefetch): parsed only (their
//      handlers live in dataserver/, which this target does not link).
// Byte 0 picks the message; the rest is its wire form.
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "dataserver.pb.h"
#include "master.pb.h"

#include "common/minmax_grid.h"
#include "common/multiscale.h"
#include "common/scene.h"
#include "common/tile_planes.h"
#include "common/zarr_store.h"
#include "master/session.h"
#include "master/view_proto.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;
namespace pb = brickray::v1;

namespace {

constexpr const char* kBaseScene = R"({
  "volume": {"path": "x"},
  "camera": {"eye": [100, 80, 60], "lookAt": [32, 24, 16], "up": [0, 0, 1], "fovy": 40},
  "image": {"width": 64, "height": 48},
  "transferFunction": {"colormap": "viridis", "opacity": [[0, 0], [255, 0.4]]},
  "render": {"mode": "dvr"}
})";

master::SessionScene sessionWithScene() {
  master::DatasetDesc ds;
  ds.name = "fuzz";
  ds.store = "/nonexistent/fuzz.zarr";
  ds.dims = {64, 48, 32};
  ds.timesteps = 3;
  ds.type = "uint8";
  master::SessionScene s({ds}, master::SessionLimits{});
  auto v = s.applyPatch("fuzz", kBaseScene);
  fuzz::note("base scene", v);
  fuzz::check(v.ok(), "the base scene is valid");
  return s;
}

void clientMessage(const pb::ClientMessage& m) {
  master::SessionScene s = sessionWithScene();
  if (m.has_scene()) {
    (void)s.applyPatch(m.scene().dataset(), m.scene().patch());
  } else if (m.has_view()) {
    (void)s.applyView(master::viewChangeFromProto(m.view()));  // as master_service.cpp converts it
  }
}

void workerMessage(const pb::WorkerMessage& m) {
  if (!m.has_result()) return;
  Image image(64, 48);
  const std::string& px = m.result().pixels();
  (void)decodePlanes(px.data(), px.size(), PixelRect{16, 16, 16, 16}, m.result().has_value(), image);
}

void attachReply(const pb::AttachReply& r) {
  std::vector<std::pair<std::string, zarr::ArrayMeta>> datasets;
  std::vector<std::pair<std::string, std::string>> levels;
  for (const auto& l : r.levels()) levels.emplace_back(l.name(), l.meta_json());
  if (levels.empty()) levels.emplace_back("", r.store_meta_json());
  for (const auto& [name, json] : levels) {
    auto meta = zarr::parseArrayMeta(json, "fuzz, level " + name);
    if (!meta) return;
    datasets.emplace_back(name, std::move(meta).value());
  }
  if (r.group()) (void)zarr::describeMultiscale(r.store_path(), r.group_attributes_json(), datasets);
}

template <class Message>
void parseOnly(const uint8_t* data, size_t size) {
  Message m;
  if (m.ParseFromArray(data, int(size))) (void)m.ByteSizeLong();
}

// One message of each kind, made with the generated setters and brickray's writers.
void writeSeeds() {
  if (!fuzz::wantSeeds()) return;
  auto seed = [](const char* name, uint8_t kind, const google::protobuf::MessageLite& m) {
    std::vector<uint8_t> bytes = {kind};
    const std::string wire = m.SerializeAsString();
    bytes.insert(bytes.end(), wire.begin(), wire.end());
    fuzz::writeSeed(name, bytes);
  };
  {
    pb::ClientMessage m;
    m.mutable_scene()->set_dataset("fuzz");
    m.mutable_scene()->set_patch(R"({"render": {"mode": "iso", "iso": {"values": [40, 90]}}, "image": {"width": 32}})");
    seed("client_scene", 0, m);
    pb::ClientMessage v;
    v.mutable_view()->mutable_eye()->set_x(-50);
    v.mutable_view()->set_fovy(30);
    v.mutable_view()->set_timestep(2);
    seed("client_view", 0, v);
  }
  {
    Image image(64, 48);
    for (size_t i = 0; i < image.rgba.size(); ++i) image.rgba[i] = float(i % 9) / 8.0f;
    auto px = encodePlanes(image, PixelRect{16, 16, 16, 16}, 1);
    pb::WorkerMessage m;
    m.mutable_result()->set_frame(1);
    m.mutable_result()->set_pixels(std::string(px->begin(), px->end()));
    seed("worker_result", 1, m);
  }
  {
    pb::MasterMessage m;
    m.mutable_frame()->set_frame(1);
    m.mutable_frame()->set_scene(kBaseScene);
    m.mutable_frame()->set_tile(32);
    seed("master_frame", 2, m);
  }
  {
    pb::AttachReply m;
    m.set_store_path("/nonexistent/fuzz.zarr");
    zarr::ArrayMeta a;
    a.shape = {1, 32, 32, 32};
    a.chunkShape = {1, 16, 16, 16};
    m.set_store_meta_json(zarr::arrayMetaJson(a));
    for (int k = 0; k < 2; ++k) {
      auto* l = m.add_levels();
      l->set_name(std::to_string(k));
      l->set_meta_json(zarr::arrayMetaJson(a));
      l->set_key_base(k * 8);
      a.shape = {1, 16, 16, 16};
    }
    m.set_group(true);
    m.set_group_attributes_json(zarr::omeAttributes(2, {1, 1, 1}, {0, 0, 0}, true, "fuzz"));
    seed("attach_reply", 3, m);
  }
  {
    const std::vector<float> v(27, 1.0f);
    const std::vector<uint8_t> g = MinMaxGrid::build(v.data(), {3, 3, 3}).serialize();
    pb::GridReply m;
    m.set_grid(std::string(g.begin(), g.end()));
    seed("grid_reply", 4, m);
  }
  {
    pb::FetchRequest m;
    m.add_keys(3);
    m.add_keys(1LL << 40);
    m.set_from_node(1);
    seed("fetch_request", 5, m);
  }
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  writeSeeds();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > (1u << 24)) return 0;
  const uint8_t* body = data + 1;
  const int n = int(size - 1);
  switch (data[0] % 6) {
    case 0: {
      pb::ClientMessage m;
      if (m.ParseFromArray(body, n)) clientMessage(m);
      break;
    }
    case 1: {
      pb::WorkerMessage m;
      if (m.ParseFromArray(body, n)) workerMessage(m);
      break;
    }
    case 2: {
      pb::MasterMessage m;
      if (m.ParseFromArray(body, n) && m.has_frame()) (void)parseScene(m.frame().scene(), "", SceneFiles::kNone);
      break;
    }
    case 3: {
      pb::AttachReply m;
      if (m.ParseFromArray(body, n)) attachReply(m);
      break;
    }
    case 4: {
      pb::GridReply m;
      if (m.ParseFromArray(body, n)) {
        const std::vector<uint8_t> grid(m.grid().begin(), m.grid().end());
        (void)MinMaxGrid::deserialize(grid, "fuzz");
      }
      break;
    }
    default:
      parseOnly<pb::AttachRequest>(body, size_t(n));
      parseOnly<pb::AcquireRequest>(body, size_t(n));
      parseOnly<pb::GridRequest>(body, size_t(n));
      parseOnly<pb::FetchRequest>(body, size_t(n));
      parseOnly<pb::PrefetchRequest>(body, size_t(n));
      break;
  }
  return 0;
}
