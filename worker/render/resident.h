// Progressive frames (render.lod.wait resident, README "Levels of detail"): while a render
// thread has `on` set, a cache-backed source does not wait for a brick that is not resident: it
// asks for the brick's load, serves it as its failed-brick voxels without an error, and sets
// `missed`; the segment iterators then end every ray at once (its pixels are thrown away) and
// the frame renderer renders those pixels again one level coarser. Sources that hold every
// brick, or load it themselves, ignore it.
#pragma once

namespace brickray::render {

struct ResidentOnly {
  bool on = false;
  bool missed = false;
};
inline thread_local ResidentOnly residentOnly;

}  // namespace brickray::render
