#include "dataserver/shm_segment.h"

#include "common/brick.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <new>
#include <vector>

namespace brickray::dataserver {

namespace {

constexpr char kMagic[8] = {'B', 'R', 'C', 'A', 'C', 'H', 'E', '1'};
constexpr uint32_t kVersion = 2;
constexpr uint32_t kMinSlots = 16;

uint64_t roundUp(uint64_t v, uint64_t a) { return (v + a - 1) / a * a; }

std::string errnoText() { return std::strerror(errno); }

}  // namespace

Result<SegmentLayout> segmentLayout(uint64_t cacheBytes, uint64_t brickBytes, uint64_t keys) {
  SegmentLayout l;
  l.brickBytes = brickBytes;
  l.slotBytes = roundUp(brickBytes + kBrickReadSlack, 4096);
  l.keys = keys;
  l.slots = cacheBytes / l.slotBytes;
  if (l.slots < kMinSlots)
    return invalidArgument("--cache-bytes " + std::to_string(cacheBytes) + " holds " + std::to_string(l.slots) +
                           " bricks of " + std::to_string(l.slotBytes) + " bytes; at least " +
                           std::to_string(kMinSlots) + " are needed (" + std::to_string(kMinSlots * l.slotBytes) +
                           " bytes)");
  if (l.slots > uint64_t(INT32_MAX)) l.slots = uint64_t(INT32_MAX);
  l.clientsOffset = roundUp(sizeof(SegmentHeader), 64);
  l.slotsOffset = roundUp(l.clientsOffset + sizeof(ClientEntry) * kMaxClients, 64);
  l.directoryOffset = roundUp(l.slotsOffset + sizeof(SlotHeader) * l.slots, 64);
  l.dataOffset = roundUp(l.directoryOffset + sizeof(int32_t) * keys, 4096);
  l.segmentBytes = l.dataOffset + l.slots * l.slotBytes;
  return l;
}

Result<Segment> Segment::create(const std::string& name, const SegmentLayout& l) {
  shm_unlink(name.c_str());  // a stale segment of a killed server with this name
  const int fd = shm_open(name.c_str(), O_CREAT | O_EXCL | O_RDWR, 0600);
  if (fd < 0) return unavailable("shared memory '" + name + "': shm_open: " + errnoText());
  if (ftruncate(fd, off_t(l.segmentBytes)) != 0) {
    const std::string why = errnoText();
    close(fd);
    shm_unlink(name.c_str());
    return resourceExhausted("shared memory '" + name + "': cannot size it to " + std::to_string(l.segmentBytes) +
                             " bytes: " + why);
  }
  void* p = mmap(nullptr, l.segmentBytes, PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
  close(fd);
  if (p == MAP_FAILED) {
    shm_unlink(name.c_str());
    return resourceExhausted("shared memory '" + name + "': mmap: " + errnoText());
  }
  Segment s;
  s.name_ = name;
  s.base_ = static_cast<uint8_t*>(p);
  s.bytes_ = l.segmentBytes;
  s.owner_ = true;
  // The object is zero-filled: construct the atomics in place, then publish the header.
  auto* h = new (s.base_) SegmentHeader{};
  h->version = kVersion;
  h->maxClients = kMaxClients;
  h->segmentBytes = l.segmentBytes;
  h->slots = l.slots;
  h->slotBytes = l.slotBytes;
  h->brickBytes = l.brickBytes;
  h->keys = l.keys;
  h->clientsOffset = l.clientsOffset;
  h->slotsOffset = l.slotsOffset;
  h->directoryOffset = l.directoryOffset;
  h->dataOffset = l.dataOffset;
  h->serverPid.store(int32_t(getpid()));
  for (uint32_t c = 0; c < kMaxClients; ++c) new (&s.client(c)) ClientEntry{};
  s.client(0).pid.store(int32_t(getpid()));
  for (uint32_t i = 0; i < l.slots; ++i) {
    auto* sh = new (&s.slot(i)) SlotHeader{};
    sh->key.store(-1);
  }
  for (uint64_t k = 0; k < l.keys; ++k) new (&s.directory(int64_t(k))) std::atomic<int32_t>(-1);
  // No fence needed: clients learn the name only from the server's Attach reply, sent after
  // this returns (the RPC's synchronisation orders the initialisation before their mapping).
  std::memcpy(h->magic, kMagic, sizeof kMagic);
  return s;
}

Result<Segment> Segment::attach(const std::string& name) {
  const int fd = shm_open(name.c_str(), O_RDWR, 0);
  if (fd < 0) return notFound("shared memory '" + name + "': shm_open: " + errnoText());
  struct stat st {};
  if (fstat(fd, &st) != 0 || size_t(st.st_size) < sizeof(SegmentHeader)) {
    close(fd);
    return dataLoss("shared memory '" + name + "': too small for a brickray cache segment");
  }
  void* p = mmap(nullptr, size_t(st.st_size), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
  close(fd);
  if (p == MAP_FAILED) return resourceExhausted("shared memory '" + name + "': mmap: " + errnoText());
  Segment s;
  s.name_ = name;
  s.base_ = static_cast<uint8_t*>(p);
  s.bytes_ = size_t(st.st_size);
  const SegmentHeader& h = s.header();
  if (std::memcmp(h.magic, kMagic, sizeof kMagic) != 0 || h.version != kVersion || h.segmentBytes != s.bytes_)
    return dataLoss("shared memory '" + name + "': not a brickray cache segment of version " +
                    std::to_string(kVersion));
  return s;
}

Segment::Segment(Segment&& o) noexcept { *this = std::move(o); }

Segment& Segment::operator=(Segment&& o) noexcept {
  if (this != &o) {
    this->~Segment();
    name_ = std::move(o.name_);
    base_ = o.base_;
    bytes_ = o.bytes_;
    owner_ = o.owner_;
    o.base_ = nullptr;
    o.owner_ = false;
  }
  return *this;
}

Segment::~Segment() {
  if (base_) munmap(base_, bytes_);
  if (owner_) shm_unlink(name_.c_str());
  base_ = nullptr;
  owner_ = false;
}

uint64_t Segment::residentBytes() const {
  const size_t page = size_t(sysconf(_SC_PAGESIZE));
  const size_t pages = (bytes_ + page - 1) / page;
  std::vector<unsigned char> v(pages);
  if (mincore(base_, bytes_, v.data()) != 0) return 0;
  uint64_t n = 0;
  for (unsigned char c : v) n += c & 1;
  return n * page;
}

}  // namespace brickray::dataserver
