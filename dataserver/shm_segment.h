// The node's shared-memory brick cache segment: layout and the lock-free client protocol.
//
// One POSIX shared-memory object per DataServer, created by it and mapped by every worker
// process of the node. Layout (all offsets 64-byte aligned, slot data 4 KiB aligned):
//
//   Header | ClientEntry[kMaxClients] | SlotHeader[slots] | directory int32[keys] | data
//
// - directory[key] is the slot that holds chunk `key` (BrickAssembler::key), or -1.
// - A slot's state word: kFree → kLoading (the server decodes the chunk into the interior)
//   → kDecoded (interior only: usable as a neighbour's source) → kFinishing → kReady (the
//   far layer copied from the neighbours); kEvicting while the server takes it back.
// - Pins: one counter per (slot, client), so the server can drop a dead client's pins
//   without knowing which ones it held. Client 0 is the server itself.
//
// Only the DataServer changes states, keys and the directory (under its own process-local
// mutex). Clients only increment and decrement their own pin counters and read, so a client
// that dies at any instruction leaves no lock held and nothing half-written: the server
// zeroes its counters when its Attach stream ends.
//
// Pinning a hit (client) and evicting (server) follow Dekker's pattern with sequentially
// consistent atomics: the client increments its pin, then reads state and key; the server
// moves the state to kEvicting, then reads the pins. At least one of them sees the other, so a
// slot is never evicted under a pin that its client trusted.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>

#include "common/error.h"

namespace brickray::dataserver {

constexpr uint32_t kMaxClients = 64;  // client 0 is the DataServer
constexpr int kStatLevels = 16;        // levels of detail counted apart (deeper ones count in the last)

enum SlotState : uint32_t { kFree = 0, kLoading = 1, kDecoded = 2, kFinishing = 3, kReady = 4, kEvicting = 5 };

struct alignas(64) SegmentHeader {
  char magic[8];  // "BRCACHE1"
  uint32_t version;
  uint32_t maxClients;
  uint64_t segmentBytes;
  uint64_t slots;
  uint64_t slotBytes;   // bytes reserved per slot (the brick's bytes rounded up to 4 KiB)
  uint64_t brickBytes;  // bytes of one (B+1)³ brick
  uint64_t keys;        // directory entries
  uint64_t clientsOffset, slotsOffset, directoryOffset, dataOffset;
  std::atomic<int32_t> serverPid;
};

struct alignas(64) ClientEntry {
  std::atomic<int32_t> pid;    // 0 when the entry is free
  std::atomic<uint64_t> hits;  // bricks this client found ready (counted by the client)
  std::atomic<uint64_t> levelHits[kStatLevels];  // … by level of detail
};

struct alignas(64) SlotHeader {
  std::atomic<uint32_t> state;
  std::atomic<uint32_t> referenced;  // CLOCK bit, set on every use
  std::atomic<int64_t> key;          // -1 when free
  std::atomic<uint32_t> pins[kMaxClients];
};

static_assert(std::atomic<uint32_t>::is_always_lock_free && std::atomic<int64_t>::is_always_lock_free &&
                  std::atomic<int32_t>::is_always_lock_free && std::atomic<uint64_t>::is_always_lock_free,
              "shared-memory atomics must be lock-free (address-free across processes)");

// The sizes of a segment for `cacheBytes` of slots of `brickBytes` each and `keys` directory
// entries. Refuses a cache too small for a minimum number of slots.
struct SegmentLayout {
  uint64_t slots = 0, slotBytes = 0, brickBytes = 0, keys = 0;
  uint64_t clientsOffset = 0, slotsOffset = 0, directoryOffset = 0, dataOffset = 0, segmentBytes = 0;
};
Result<SegmentLayout> segmentLayout(uint64_t cacheBytes, uint64_t brickBytes, uint64_t keys);

// A mapping of the segment. The creator (the DataServer) unlinks the name when it is
// destroyed; attachers only unmap.
class Segment {
 public:
  // Creates /name (replacing a stale object of that name left by a killed server) and
  // initialises it: every slot free, every directory entry -1.
  static Result<Segment> create(const std::string& name, const SegmentLayout& layout);
  static Result<Segment> attach(const std::string& name);
  Segment() = default;
  Segment(Segment&& o) noexcept;
  Segment& operator=(Segment&& o) noexcept;
  Segment(const Segment&) = delete;
  Segment& operator=(const Segment&) = delete;
  ~Segment();

  const std::string& name() const { return name_; }
  SegmentHeader& header() const { return *reinterpret_cast<SegmentHeader*>(base_); }
  ClientEntry& client(uint32_t c) const {
    return reinterpret_cast<ClientEntry*>(base_ + header().clientsOffset)[c];
  }
  SlotHeader& slot(uint32_t s) const { return reinterpret_cast<SlotHeader*>(base_ + header().slotsOffset)[s]; }
  std::atomic<int32_t>& directory(int64_t key) const {
    return reinterpret_cast<std::atomic<int32_t>*>(base_ + header().directoryOffset)[key];
  }
  uint8_t* data(uint32_t s) const { return base_ + header().dataOffset + uint64_t(s) * header().slotBytes; }
  uint32_t slots() const { return uint32_t(header().slots); }
  int64_t keys() const { return int64_t(header().keys); }
  // Bytes of the segment resident in memory (shared pages touched so far).
  uint64_t residentBytes() const;

  // Client side of the pin protocol: pins slot directory[key] for `client` when it holds the
  // key ready, returning the slot, else -1 (the caller asks the DataServer).
  int32_t pinIfReady(int64_t key, uint32_t client) const {
    const int32_t s = directory(key).load(std::memory_order_acquire);
    if (s < 0) return -1;
    SlotHeader& h = slot(uint32_t(s));
    h.pins[client].fetch_add(1, std::memory_order_seq_cst);
    if (h.state.load(std::memory_order_seq_cst) == kReady && h.key.load(std::memory_order_seq_cst) == key) {
      h.referenced.store(1, std::memory_order_relaxed);
      return s;
    }
    h.pins[client].fetch_sub(1, std::memory_order_release);
    return -1;
  }
  void unpin(int32_t s, uint32_t client) const {
    slot(uint32_t(s)).pins[client].fetch_sub(1, std::memory_order_release);
  }

 private:
  std::string name_;
  uint8_t* base_ = nullptr;
  size_t bytes_ = 0;
  bool owner_ = false;
};

}  // namespace brickray::dataserver
