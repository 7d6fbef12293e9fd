// Every integration test is checked for processes and shared-memory segments it left behind
// (tests/support/leftovers.h).
#include "tests/support/leftovers.h"

namespace {
const bool kInstalled = (brickray::test::installLeftoverCheck(), true);
}  // namespace
