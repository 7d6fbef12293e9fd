#include "dataserver/chunk_source.h"

#include <chrono>

#include <map>

namespace brickray::dataserver {

int ownerOf(int64_t key, int nodes) {
  if (nodes <= 1) return 0;
  uint64_t z = uint64_t(key) + 0x9e3779b97f4a7c15ull;  // splitmix64: stable across builds and hosts
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  z ^= z >> 31;
  return int(z % uint64_t(nodes));
}

ChunkSource::ChunkSource(std::vector<ChunkLevel> levels, int node, int nodes, FetchMode mode, PeerFetch peerFetch,
                         uint64_t cacheBytes)
    : levels_(std::move(levels)),
      node_(node),
      nodes_(nodes),
      mode_(mode),
      peerFetch_(std::move(peerFetch)),
      capacity_(cacheBytes) {}

const ChunkLevel* ChunkSource::locate(int64_t key, int64_t& local) const {
  for (size_t i = levels_.size(); i-- > 0;)
    if (key >= levels_[i].keyBase) {
      local = key - levels_[i].keyBase;
      return local < levels_[i].assembler->keys() ? &levels_[i] : nullptr;
    }
  return nullptr;
}

std::string ChunkSource::chunkName(int64_t key) const {
  int64_t local, t;
  Vec3l c;
  const ChunkLevel* l = locate(key, local);
  if (!l) return "chunk key " + std::to_string(key);
  l->assembler->decompose(local, t, c);
  const std::string k = zarr::chunkKey(l->assembler->chunkIndex(t, c));
  return l->name.empty() ? k : l->name + "/" + k;
}

ChunkStats ChunkSource::stats() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return stats_;
}

Result<StoredChunk> ChunkSource::readStore(int64_t key) {
  int64_t local, t;
  Vec3l c;
  const ChunkLevel* l = locate(key, local);
  if (!l) return outOfRange("chunk key " + std::to_string(key) + " is outside the dataset");
  l->assembler->decompose(local, t, c);
  auto r = l->reader->readEncoded(l->assembler->chunkIndex(t, c));
  if (!r) return r.error();
  std::lock_guard<std::mutex> lock(mutex_);
  ++stats_.storeReads;
  stats_.storeBytes += r->size();
  return StoredChunk(std::make_shared<const std::vector<uint8_t>>(std::move(r).value()));
}

bool ChunkSource::claim(int64_t key, std::unique_lock<std::mutex>& lock, StoredChunk& found) {
  for (;;) {
    auto it = entries_.find(key);
    if (it == entries_.end()) {
      entries_.emplace(key, Entry{});
      return true;
    }
    if (it->second.ready) {
      lru_.splice(lru_.begin(), lru_, it->second.lru);
      found = it->second.bytes;
      return false;
    }
    changed_.wait(lock);
    if (entries_.find(key) == entries_.end() && failures_.count(key)) {
      found = nullptr;  // the fetch this thread waited for failed
      return false;
    }
  }
}

void ChunkSource::publish(int64_t key, const Result<StoredChunk>& r) {
  // Lock held.
  if (!r) {
    entries_.erase(key);
    failures_.insert_or_assign(key, r.error());
    changed_.notify_all();
    return;
  }
  failures_.erase(key);
  Entry& e = entries_[key];
  e.ready = true;
  e.bytes = *r;
  lru_.push_front(key);
  e.lru = lru_.begin();
  bytes_ += (*r)->size();
  while (bytes_ > capacity_ && lru_.size() > 1) {
    const int64_t old = lru_.back();
    lru_.pop_back();
    auto it = entries_.find(old);
    bytes_ -= it->second.bytes->size();
    entries_.erase(it);
  }
  changed_.notify_all();
}

Result<StoredChunk> ChunkSource::getFrom(int64_t key, bool own) {
  std::unique_lock<std::mutex> lock(mutex_);
  StoredChunk found;
  if (!claim(key, lock, found)) {
    if (found) return found;
    return failures_.at(key);
  }
  lock.unlock();
  Result<StoredChunk> r = internalError("unset");
  if (own || mode_ == FetchMode::kStore || nodes_ <= 1 || ownerOf(key, nodes_) == node_) {
    r = readStore(key);
  } else {
    const int owner = ownerOf(key, nodes_);
    bool delivered = false;
    const auto t0 = std::chrono::steady_clock::now();
    Status st = peerFetch_(owner, {key}, [&](int64_t k, Result<std::vector<uint8_t>> bytes) {
      if (k != key) return;
      delivered = true;
      if (!bytes) {
        r = bytes.error();
        return;
      }
      std::lock_guard<std::mutex> g(mutex_);
      ++stats_.peerFetches;
      stats_.bytesIn += bytes->size();
      r = StoredChunk(std::make_shared<const std::vector<uint8_t>>(std::move(bytes).value()));
    });
    {
      std::lock_guard<std::mutex> g(mutex_);
      stats_.peerWaitMicros += uint64_t(
          std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::steady_clock::now() - t0).count());
    }
    if (!delivered)
      r = st ? internalError("node " + std::to_string(owner) + " did not send chunk " + chunkName(key))
             : Error{st.error().code, "fetching chunk " + chunkName(key) + " from node " + std::to_string(owner) + ": " +
                                          st.error().message};
  }
  lock.lock();
  publish(key, r);
  return r;
}

Result<StoredChunk> ChunkSource::get(int64_t key) { return getFrom(key, false); }

Result<StoredChunk> ChunkSource::serve(int64_t key, int fromNode) {
  if (mode_ == FetchMode::kPeer && ownerOf(key, nodes_) != node_)
    return failedPrecondition("node " + std::to_string(node_) + " does not own chunk " + chunkName(key) +
                              " (asked by node " + std::to_string(fromNode) + "; its owner is node " +
                              std::to_string(ownerOf(key, nodes_)) + ")");
  auto r = getFrom(key, true);
  if (r) {
    std::lock_guard<std::mutex> lock(mutex_);
    ++stats_.peerServed;
    stats_.bytesOut += (*r)->size();
  }
  return r;
}

void ChunkSource::prefetch(const int64_t* keys, int n) {
  if (mode_ == FetchMode::kStore || nodes_ <= 1) return;
  std::map<int, std::vector<int64_t>> byOwner;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (int i = 0; i < n; ++i) {
      const int owner = ownerOf(keys[i], nodes_);
      if (owner == node_ || entries_.count(keys[i])) continue;  // own chunks are read when needed
      entries_.emplace(keys[i], Entry{});                      // in flight: others wait for it
      byOwner[owner].push_back(keys[i]);
    }
  }
  for (auto& [owner, list] : byOwner) {
    std::map<int64_t, bool> pending;
    for (int64_t k : list) pending[k] = true;
    Status st = peerFetch_(owner, list, [&](int64_t k, Result<std::vector<uint8_t>> bytes) {
      auto it = pending.find(k);
      if (it == pending.end() || !it->second) return;
      it->second = false;
      Result<StoredChunk> r = bytes ? Result<StoredChunk>(StoredChunk(
                                          std::make_shared<const std::vector<uint8_t>>(std::move(bytes).value())))
                                    : Result<StoredChunk>(bytes.error());
      std::lock_guard<std::mutex> lock(mutex_);
      if (r) {
        ++stats_.peerFetches;
        stats_.bytesIn += (*r)->size();
      }
      publish(k, r);
    });
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& [k, open] : pending)
      if (open)
        publish(k, Error{st ? ErrorCode::kInternal : st.error().code,
                         "fetching chunk " + chunkName(k) + " from node " + std::to_string(owner) + ": " +
                             (st ? std::string("not sent") : st.error().message)});
  }
}

}  // namespace brickray::dataserver
