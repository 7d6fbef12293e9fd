// Helpers shared by the libFuzzer targets: a private scratch folder per process, files written
// into it, seed output for scripts/fuzz.sh, and a check that turns a broken invariant into a
// crash libFuzzer reports.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace brickray::fuzz {

// A folder only this process uses, under /dev/shm when it is writable (else $TMPDIR or /tmp),
// created on first use and removed when the process exits normally.
const std::string& scratchDir();

// Writes `size` bytes to `path` (replacing it); aborts when it cannot, since a harness that
// cannot write its input tests nothing.
void writeFile(const std::string& path, const void* data, size_t size);

// When $BRICKRAY_FUZZ_SEED_DIR is set, writes `bytes` there as seed `name` (scripts/fuzz.sh
// asks each target for seeds made with brickray's own writers before it fuzzes).
void writeSeed(const std::string& name, const std::vector<uint8_t>& bytes);
bool wantSeeds();

// With $BRICKRAY_FUZZ_VERBOSE set, prints `what` and the result (for checking seeds by hand:
// `BRICKRAY_FUZZ_VERBOSE=1 brickray_fuzz_scene seeds/scene/*`).
template <class R>
void note(const char* what, const R& result);
void noteText(const char* what, bool ok, const std::string& error);

// Aborts with `what` when `ok` is false: for invariants the code under test promises (a
// round trip that must hold), which libFuzzer then reports as a crash with the input.
void check(bool ok, const char* what);

template <class R>
void note(const char* what, const R& result) {
  noteText(what, result.ok(), result.ok() ? std::string() : result.error().toString());
}

}  // namespace brickray::fuzz
