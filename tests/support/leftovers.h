// What a test must not leave behind, checked after every test of a binary that installs it
// (the integration and CLI binaries do, from a static initialiser).
//
// After each test:
// - processes: every process whose environment carries BRICKRAY_TEST_OWNER=<this binary's
//   pid> (process.h: all children of test::Process and whatever they started, also when
//   re-parented to init) must be gone within a few seconds; a survivor fails the test, named
//   by pid and command line, and is then killed;
// - shared memory: every /dev/shm/brickray-* segment that appeared during the test must be
//   gone, or still mapped by a live process (a concurrent test's DataServer), within a few
//   seconds; an orphan fails the test, named, and is then removed.
// Failures are reported in the test they belong to (OnTestEnd runs before the result is
// printed), so ctest shows which test leaked.
#pragma once

namespace brickray::test {

void installLeftoverCheck();

}  // namespace brickray::test
