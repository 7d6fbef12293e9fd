#include "common/memory.h"

#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <limits>
#include <sstream>

namespace brickray {

uint64_t allocatableBytes() {
  uint64_t best = std::numeric_limits<uint64_t>::max();
  std::ifstream meminfo("/proc/meminfo");
  std::string key;
  uint64_t kb = 0;
  std::string unit;
  while (meminfo >> key >> kb >> unit)
    if (key == "MemAvailable:") {
      best = std::min(best, kb * 1024);
      break;
    }
  rlimit lim{};
  if (getrlimit(RLIMIT_AS, &lim) == 0 && lim.rlim_cur != RLIM_INFINITY) {
    uint64_t pages = 0;
    std::ifstream statm("/proc/self/statm");
    statm >> pages;
    const uint64_t used = pages * uint64_t(sysconf(_SC_PAGESIZE));
    best = std::min(best, uint64_t(lim.rlim_cur) > used ? uint64_t(lim.rlim_cur) - used : 0);
  }
  return best;
}

Status checkAllocatable(uint64_t bytes, const std::string& what) {
  const uint64_t have = allocatableBytes();
  if (bytes <= have) return okStatus();
  char buf[160];
  std::snprintf(buf, sizeof buf, " needs %.0f MB, more than the %.0f MB this process can allocate", double(bytes) / 1e6,
                double(have) / 1e6);
  return resourceExhausted(what + buf + " (the memory available, within any `ulimit -v`)");
}

}  // namespace brickray
