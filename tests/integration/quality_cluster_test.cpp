// Error-budgeted rendering through the cluster (real processes on loopback): a scene with
// render.quality.target is rendered with the settings the dataset's quality model (saved beside
// the store by a study) chooses; the frame says which and equals the single-process render of
// those settings; without a model for the scene the session is refused, naming the dataset and
// no server path.
#include "tests/integration/cluster_fixture.h"

#include "common/quality_model.h"
#include "worker/study/quality.h"
#include "worker/study/study.h"

namespace {

using namespace brickray;
using namespace brickray::test::cluster;

json qualityScene(const std::string& store) {
  json j = sphereScene(store, 48, {{"mode", "dvr"}});
  j["transferFunction"] = {{"colormap", "viridis"}, {"opacity", {{40, 0.0}, {120, 0.2}, {255, 0.6}}}};
  return j;
}

TEST(Cluster, AQualityTargetRendersTheSettingsTheDatasetsModelChooses) {
  const std::string store = test::tempDir() + "/qsphere.zarr";
  ASSERT_TRUE(ingestSphere(store, 40));
  // The model: a study of the scene on the store, saved beside it.
  const json plain = qualityScene(store);
  const std::string scenePath = test::tempDir() + "/qsphere_scene.json";
  std::ofstream(scenePath) << plain.dump();
  study::StudyOptions so;
  so.scenePath = scenePath;
  so.views = 3;
  so.width = so.height = 48;
  so.knobs = {"dvr.step", "dvr.ertThreshold"};
  auto fitted = study::runStudy(so);
  ASSERT_TRUE(fitted.ok()) << fitted.error().toString();
  QualityModel model = study::modelOf(*fitted);
  ASSERT_TRUE(saveModel(model, modelPathFor(store)).ok());
  // A target between the fastest and the most accurate setting's predicted PSNR: a real choice.
  std::vector<double> bounds;
  for (const auto& e : model.entries) bounds.push_back(predictedBound(e.psnr, true));
  std::sort(bounds.begin(), bounds.end());
  ASSERT_LT(bounds.front() + 1.0, bounds.back()) << "the settings should differ in accuracy";
  QualityTarget target;
  target.metric = QualityTarget::Metric::kPsnr;
  target.value = std::floor(0.5 * (bounds.front() + bounds.back()));
  auto choice = choose(model, target);
  ASSERT_TRUE(choice.ok() && choice->met);
  json chosen = plain;
  applySetting(choice->setting, chosen);
  auto chosenScene = parseScene(chosen.dump(), "");
  ASSERT_TRUE(chosenScene.ok()) << chosenScene.error().toString();
  auto source = render::StoreBrickSource::open(store);
  ASSERT_TRUE(source.ok());
  auto want = render::renderFrame(*chosenScene, **source, {});
  ASSERT_TRUE(want.ok());
  test::expectNonTrivial(want->image, "the chosen settings' render", 0.05, 8);

  Cluster c(1, 2, {}, 32, store);
  json withTarget = plain;
  withTarget["render"]["quality"] = {{"target", {{"psnr", target.value}}}};
  auto f = c.client().renderFrame("qsphere", withTarget.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_TRUE(f.ok()) << f.error().toString();
  expectSame(decode(*f), want->image, "the frame of the chosen settings");
  EXPECT_NE(f->stats.quality.find("target psnr >= "), std::string::npos) << f->stats.quality;
  EXPECT_NE(f->stats.quality.find(choice->setting.label()), std::string::npos) << f->stats.quality;
  EXPECT_NE(f->stats.quality.find("model dataset 'qsphere'"), std::string::npos) << f->stats.quality;
  EXPECT_EQ(f->stats.quality.find(test::tempDir()), std::string::npos) << "no server path: " << f->stats.quality;

  // A session streams the choice in every frame's stats.
  auto s = rawSession(c, withTarget.dump(), "qsphere");
  ASSERT_TRUE(s.ok()) << s.error().toString();
  ASSERT_TRUE((*s)->requestFrame(1).ok());
  auto frame = (*s)->nextFrame(std::chrono::seconds(60));
  ASSERT_TRUE(frame.ok()) << frame.error().toString();
  EXPECT_EQ(frame->stats.quality, f->stats.quality);

  // Another transfer function has no model: refused, naming the dataset, not the store.
  json other = withTarget;
  other["transferFunction"]["colormap"] = "grayscale";
  auto refused = c.client().renderFrame("qsphere", other.dump(), master::FrameEncoding::kRawZstd);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.error().message.find("dataset 'qsphere' has no quality model for this scene"), std::string::npos)
      << refused.error().message;
  EXPECT_EQ(refused.error().message.find(test::tempDir()), std::string::npos) << refused.error().message;
}

}  // namespace
