// brickray_cache_probe: a worker-like client of a DataServer for the integration tests.
//   read SOCKET FIRST COUNT   pins bricks FIRST … FIRST+COUNT−1 one at a time, hashes each
//                             brick's bytes in the slot (zero-copy) and releases it; prints
//                             "error KEY MESSAGE" per failure, then a summary line
//   hold SOCKET FIRST COUNT   pins those bricks, prints "holding", and waits to be killed
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <string>

#include "dataserver/cache_client.h"

namespace {

long rssAnonKb() {
  std::ifstream f("/proc/self/status");
  std::string line;
  while (std::getline(f, line))
    if (line.rfind("RssAnon:", 0) == 0) return std::atol(line.c_str() + 8);
  return -1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 5) {
    std::fprintf(stderr, "usage: %s read|hold SOCKET FIRST COUNT\n", argv[0]);
    return 2;
  }
  const std::string mode = argv[1];
  const long long first = std::atoll(argv[3]), count = std::atoll(argv[4]);
  auto client = brickray::dataserver::CacheClient::connect(argv[2]);
  if (!client) {
    std::fprintf(stderr, "error: %s\n", client.error().message.c_str());
    return 1;
  }
  auto& c = **client;
  const size_t bytes = c.segment().header().brickBytes;
  const long rssBefore = rssAnonKb();
  if (mode == "hold") {
    for (long long k = first; k < first + count; ++k) {
      auto s = c.acquire(k);
      if (!s) {
        std::printf("error %lld %s\n", k, s.error().message.c_str());
        return 1;
      }
    }
    std::printf("holding %lld\n", count);
    std::fflush(stdout);
    for (;;) pause();
  }
  uint64_t h = 1469598103934665603ull;  // FNV-1a over every brick read, in key order
  long long failed = 0;
  for (long long k = first; k < first + count; ++k) {
    auto s = c.acquire(k);
    if (!s) {
      ++failed;
      std::printf("error %lld %s\n", k, s.error().message.c_str());
      continue;
    }
    const uint8_t* p = c.data(*s);
    for (size_t i = 0; i < bytes; ++i) h = (h ^ p[i]) * 1099511628211ull;
    c.release(*s);
  }
  std::printf("checksum %016llx keys %lld failed %lld rss_anon_kb %ld %ld\n", (unsigned long long)h, count, failed,
              rssBefore, rssAnonKb());
  return 0;
}
