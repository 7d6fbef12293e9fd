#include "worker/cli/study_command.h"

#include <cstdio>
#include <memory>
#include <string>
#include <vector>

#include "common/scene.h"
#include "worker/render/open_source.h"
#include "worker/study/quality.h"
#include "worker/study/report.h"
#include "worker/study/study.h"

namespace brickray::cli {
namespace {

struct StudyArgs {
  std::string scene;
  std::string out;
  std::vector<std::string> knobs;
  std::vector<std::string> values;
  int views = 4;
  int orbit = 0;
  int firstView = 0;
  std::string size = "256x256";
  int threads = 0;
  int repeat = 1;
  std::string referenceFilter = "trilinear";
  bool saveModel = false;
  bool listKnobs = false;
};

Result<std::pair<int, int>> parseSize(const std::string& s) {
  int w = 0, h = 0;
  char extra = 0;
  if (s == "scene") return std::make_pair(0, 0);
  if (std::sscanf(s.c_str(), "%dx%d%c", &w, &h, &extra) != 2 || w < 1 || h < 1 || w > 8192 || h > 8192)
    return invalidArgument("--size '" + s + "': expected WxH (1..8192 each) or 'scene'");
  return std::make_pair(w, h);
}

int runStudyCommand(const StudyArgs& a) {
  if (a.listKnobs) {
    auto scene = loadScene(a.scene);
    if (!scene) return fail(scene.error());
    auto src = render::openBrickSource(*scene);
    if (!src) return fail(src.error());
    auto knobs = study::knobsFor(*scene, (*src)->levelCount(), {});
    if (!knobs) return fail(knobs.error());
    for (const study::Knob& k : *knobs) {
      std::string vals;
      for (const auto& v : k.values) vals += (vals.empty() ? "" : " ") + (v.is_string() ? v.get<std::string>() : v.dump());
      std::printf("%-18s %s\n", k.name.c_str(), vals.c_str());
    }
    return 0;
  }
  if (a.out.empty()) return fail(invalidArgument("-o DIR is required (where study.tsv, study.json, the plots go)"));
  auto size = parseSize(a.size);
  if (!size) return fail(size.error());
  study::StudyOptions o;
  o.scenePath = a.scene;
  o.knobs = a.knobs;
  o.values = a.values;
  if (a.referenceFilter == "trilinear") o.referenceFilter = FilterMode::kTrilinear;
  else if (a.referenceFilter == "tricubic") o.referenceFilter = FilterMode::kTricubic;
  else if (a.referenceFilter == "tricubic-prefiltered") o.referenceFilter = FilterMode::kTricubicPrefiltered;
  else
    return fail(invalidArgument("--reference-filter '" + a.referenceFilter +
                                "': expected trilinear, tricubic or tricubic-prefiltered"));
  o.views = a.views;
  o.orbitFrames = a.orbit;
  o.viewOffset = a.firstView;
  o.width = size->first;
  o.height = size->second;
  o.threads = a.threads;
  o.repeat = a.repeat;
  o.progress = [](const std::string& line) {
    std::fprintf(stderr, "study: %s\n", line.c_str());
    std::fflush(stderr);
  };
  auto r = study::runStudy(o);
  if (!r) return fail(r.error());
  auto written = study::writeStudy(*r, a.out);
  if (!written) return fail(written.error());
  for (const std::string& line : study::verdict(*r)) std::printf("%s\n", line.c_str());
  std::printf("wrote %zu files to %s (study.tsv, study.json, verdict.txt, pareto_*.png)\n", written->size(),
              a.out.c_str());
  if (a.saveModel) {
    auto scene = loadScene(a.scene);
    if (!scene) return fail(scene.error());
    const std::string path = modelPathFor(scene->volumePath);
    if (path.empty())
      return fail(invalidArgument("--save-model: a built-in volume (" + scene->volumePath +
                                  ") has no folder to keep a model in; render.quality computes one on first use"));
    QualityModel m = study::modelOf(*r);
    if (Status st = saveModel(m, path); !st) return fail(st.error());
    std::printf("quality model saved beside the volume: %s\n", path.c_str());
  }
  return 0;
}

}  // namespace

Command addStudyCommand(CLI::App& app) {
  auto a = std::make_shared<StudyArgs>();
  CLI::App* c = app.add_subcommand(
      "study",
      "Measure the speed/accuracy trade of a scene: sweep the knobs of its mode, time each setting over views "
      "about its lookAt and measure its error against a reference render; write study.tsv, study.json, one Pareto-front PNG per "
      "error metric and a verdict");
  c->add_option("scene", a->scene, "Scene JSON file (its mode and volume are studied)")->required();
  c->add_option("-o,--output", a->out, "Output folder (created)");
  c->add_option("--knobs", a->knobs,
                "Only these knobs (comma separated; --list-knobs shows the scene's); the others keep the scene's values")
      ->delimiter(',');
  c->add_option("--values", a->values,
                "KNOB=V1,V2,...: sweep these values of a knob instead of its defaults (repeatable; e.g. "
                "--values dvr.step=1,0.5,0.25 --values filter=trilinear)");
  c->add_option("--views", a->views,
                "Views about lookAt, each turned a golden angle (137.5 deg) about the up axis from the last (timed: "
                "median; errors per view)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  c->add_option("--orbit", a->orbit,
                "Instead of golden angles, the views are frames of a regular orbit of N frames (with --first-view: "
                "held-out views of a fitted study)")
      ->check(CLI::Range(1, 100000));
  c->add_option("--first-view", a->firstView, "The first view's index (frame of --orbit, or golden-angle step; default 0)")
      ->check(CLI::Range(0, 100000));
  c->add_option("--size", a->size, "Image size of the study, WxH, or 'scene' for the scene's image size")
      ->capture_default_str();
  c->add_option("--threads", a->threads, "Render threads (default: all cores)")->check(CLI::Range(1, 1024));
  c->add_option("--repeat", a->repeat, "Timed renders per view (its time is their median)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  c->add_option("--reference-filter", a->referenceFilter,
                 "The reference's filter: trilinear (the field the fast paths approximate), tricubic or "
                 "tricubic-prefiltered (the interpolating B-spline: slow, and every trilinear setting's error "
                 "then includes the difference of the fields)")
      ->capture_default_str();
  c->add_flag("--save-model", a->saveModel,
              "Save the measurements as the quality model beside the volume (VOLUME.quality.json), used by "
              "render.quality targets");
  c->add_flag("--list-knobs", a->listKnobs, "Print the knobs of the scene's mode and their swept values, and exit");
  return Command{c, [a] { return runStudyCommand(*a); }};
}

}  // namespace brickray::cli
