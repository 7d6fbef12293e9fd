// Surfaces through the cluster (real processes on loopback): a scene names a mesh by its file
// name in the dataset's STORE/surfaces/; every worker reads and builds it, and the frame equals
// the single-process render bit for bit. A client path or an unknown name is refused, naming
// the dataset and its surfaces, never a server path.
#include "tests/integration/cluster_fixture.h"

#include <filesystem>

#include "common/mesh.h"
#include "worker/render/extract.h"

namespace {

using namespace brickray;
using namespace brickray::test::cluster;

TEST(Cluster, SurfacesByDatasetNameRenderAsInOneProcess) {
  const std::string store = test::tempDir() + "/msphere.zarr";
  ASSERT_TRUE(ingestSphere(store, 40));
  {
    auto source = render::StoreBrickSource::open(store);
    ASSERT_TRUE(source.ok());
    auto mesh = render::extractIsoSurface(**source, 0, 150.0);
    ASSERT_TRUE(mesh.ok()) << mesh.error().toString();
    std::filesystem::create_directories(store + "/surfaces");
    ASSERT_TRUE(writePly(store + "/surfaces/core.ply", *mesh).ok());
  }
  // A transparent iso-shell around an opaque extracted core, a transparent plane through both.
  json j = sphereScene(store, 64, {{"mode", "iso"}, {"iso", {{"values", {60}}, {"opacities", {0.4}}}}});
  j["surfaces"] = {{{"path", "core.ply"}, {"color", {0.9, 0.5, 0.2}}},
                   {{"vertices", {{-2, -2, 0.1}, {2, -2, 0.1}, {2, 2, 0.1}, {-2, 2, 0.1}}},
                    {"triangles", {{0, 1, 2}, {0, 2, 3}}},
                    {"color", {0.2, 0.4, 0.9}},
                    {"opacity", 0.3}}};
  json local = j;
  local["surfaces"][0]["path"] = store + "/surfaces/core.ply";
  auto scene = parseScene(local.dump(), "");
  ASSERT_TRUE(scene.ok()) << scene.error().toString();
  auto source = render::StoreBrickSource::open(store);
  ASSERT_TRUE(source.ok());
  auto want = render::renderFrame(*scene, **source, {});
  ASSERT_TRUE(want.ok()) << want.error().toString();
  test::expectNonTrivial(want->image, "the single-process render", 0.05, 8);

  Cluster c(2, 2, {}, 16, store);
  auto f = c.client().renderFrame("msphere", j.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  expectSame(decode(*f), want->image, "the cluster's frame with surfaces");
  // A second frame (camera moved) on the same workers: their BVH is reused, the frame exact.
  json moved = j;
  moved["camera"]["eye"] = {2.5, 3, 2};
  local["camera"] = moved["camera"];
  auto movedScene = parseScene(local.dump(), "");
  ASSERT_TRUE(movedScene.ok());
  auto want2 = render::renderFrame(*movedScene, **source, {});
  ASSERT_TRUE(want2.ok());
  auto f2 = c.client().renderFrame("msphere", moved.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_TRUE(f2.ok()) << f2.error().toString();
  expectSame(decode(*f2), want2->image, "the moved frame");

  for (const std::string& bad : {store + "/surfaces/core.ply", std::string("../msphere.zarr/surfaces/core.ply"),
                                 std::string("missing.ply")}) {
    json b = j;
    b["surfaces"][0]["path"] = bad;
    auto refused = c.client().renderFrame("msphere", b.dump(), master::FrameEncoding::kRawZstd);
    ASSERT_FALSE(refused.ok()) << bad;
    EXPECT_NE(refused.error().message.find("dataset 'msphere'"), std::string::npos) << refused.error().message;
    EXPECT_NE(refused.error().message.find("its surfaces: core.ply"), std::string::npos) << refused.error().message;
    EXPECT_EQ(refused.error().message.find(test::tempDir()), std::string::npos) << refused.error().message;
  }
}

}  // namespace
