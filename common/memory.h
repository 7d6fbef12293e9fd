// What this process can still allocate, for limits that must fail with a clear error before an
// allocation would throw std::bad_alloc (or be killed): the smaller of the memory the kernel
// reports available (MemAvailable) and what the address-space limit (RLIMIT_AS, `ulimit -v`)
// leaves over the process's current address space.
#pragma once

#include <cstdint>
#include <string>

#include "common/error.h"

namespace brickray {

// Bytes; UINT64_MAX when neither is known.
uint64_t allocatableBytes();

// ok when `bytes` fit in allocatableBytes(), else RESOURCE_EXHAUSTED: "<what> needs N MB, more
// than the M MB this process can allocate (…)".
Status checkAllocatable(uint64_t bytes, const std::string& what);

}  // namespace brickray
