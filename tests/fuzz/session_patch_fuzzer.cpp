// A client's Connect stream: two JSON merge patches applied to one master::SessionScene (the
// first is normally the whole scene). The input is split at its first NUL byte; without one
// it is a single patch. A refused patch must leave the scene and its version as they were.
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>

#include "master/session.h"
#include "tests/fuzz/fuzz_support.h"

using namespace brickray;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const char* text = reinterpret_cast<const char*>(data);
  const void* nul = std::memchr(data, 0, size);
  const size_t first = nul ? size_t(static_cast<const uint8_t*>(nul) - data) : size;

  master::DatasetDesc ds;
  ds.name = "fuzz";
  ds.store = "/nonexistent/fuzz.zarr";
  ds.dims = {64, 48, 32};
  ds.timesteps = 3;
  ds.type = "uint8";
  master::SessionScene session({ds}, master::SessionLimits{});

  auto v1 = session.applyPatch("", std::string(text, first));
  fuzz::note("first patch", v1);
  fuzz::check(v1.ok() == session.hasScene(), "a scene exists exactly when the first patch was taken");
  if (!nul) return 0;
  const uint64_t before = session.version();
  const std::string jsonBefore = session.sceneJson();
  auto v2 = session.applyPatch(first % 2 ? "fuzz" : "", std::string(text + first + 1, size - first - 1));
  fuzz::note("second patch", v2);
  if (v2.ok()) {
    fuzz::check(*v2 == before + 1 && session.version() == before + 1, "a taken patch bumps the version by one");
  } else {
    fuzz::check(session.version() == before && session.sceneJson() == jsonBefore,
                "a refused patch leaves the scene as it was");
  }
  return 0;
}
