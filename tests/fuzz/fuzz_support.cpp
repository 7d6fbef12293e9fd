#include "tests/fuzz/fuzz_support.h"

#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <system_error>

namespace brickray::fuzz {

namespace fs = std::filesystem;

namespace {

// Folders of fuzz processes that died (a crash skips the exit handler): their pid is gone.
void removeDeadSiblings(const std::string& base) {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(base, ec)) {
    const std::string name = e.path().filename().string();
    const std::string prefix = "brfuzz-";
    if (name.rfind(prefix, 0) != 0) continue;
    const std::string pid = name.substr(prefix.size());
    if (pid.empty() || pid.find_first_not_of("0123456789") != std::string::npos) continue;
    if (!fs::exists("/proc/" + pid, ec)) fs::remove_all(e.path(), ec);
  }
}

std::string makeScratchDir() {
  std::string base = "/dev/shm";
  if (access(base.c_str(), W_OK) != 0) {
    const char* tmp = std::getenv("TMPDIR");
    base = tmp && *tmp ? tmp : "/tmp";
  }
  removeDeadSiblings(base);
  const std::string dir = base + "/brfuzz-" + std::to_string(getpid());
  std::error_code ec;
  fs::remove_all(dir, ec);
  fs::create_directories(dir, ec);
  if (ec) {
    std::fprintf(stderr, "fuzz: cannot create scratch folder %s: %s\n", dir.c_str(), ec.message().c_str());
    std::abort();
  }
  return dir;
}

}  // namespace

const std::string& scratchDir() {
  // Never destroyed: the exit handler that removes the folder runs after static destructors.
  static const std::string* dir = [] {
    auto* d = new std::string(makeScratchDir());
    std::atexit([] {
      std::error_code ec;
      fs::remove_all(*dir, ec);
    });
    return d;
  }();
  return *dir;
}

void writeFile(const std::string& path, const void* data, size_t size) {
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f || (size > 0 && std::fwrite(data, 1, size, f) != size) || std::fclose(f) != 0) {
    std::fprintf(stderr, "fuzz: cannot write %s\n", path.c_str());
    std::abort();
  }
}

bool wantSeeds() {
  const char* dir = std::getenv("BRICKRAY_FUZZ_SEED_DIR");
  return dir && *dir;
}

void writeSeed(const std::string& name, const std::vector<uint8_t>& bytes) {
  if (!wantSeeds()) return;
  const std::string dir = std::getenv("BRICKRAY_FUZZ_SEED_DIR");
  std::error_code ec;
  fs::create_directories(dir, ec);
  writeFile(dir + "/" + name, bytes.data(), bytes.size());
}

void noteText(const char* what, bool ok, const std::string& error) {
  static const bool verbose = std::getenv("BRICKRAY_FUZZ_VERBOSE") != nullptr;
  if (verbose) std::fprintf(stderr, "fuzz: %s: %s\n", what, ok ? "ok" : error.c_str());
}

void check(bool ok, const char* what) {
  if (ok) return;
  std::fprintf(stderr, "fuzz: invariant broken: %s\n", what);
  std::abort();
}

}  // namespace brickray::fuzz
