#include "dataserver/data_server.h"

#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <iterator>
#include <filesystem>

namespace brickray::dataserver {

Result<std::unique_ptr<DataServerCore>> DataServerCore::open(const DataServerOptions& options, PeerFetch peerFetch) {
  if (options.nodes < 1 || options.node < 0 || options.node >= options.nodes)
    return invalidArgument("--node " + std::to_string(options.node) + " is not an index among --nodes " +
                           std::to_string(options.nodes));
  std::unique_ptr<DataServerCore> s(new DataServerCore());
  s->options_ = options;
  if (s->options_.shmName.empty())
    s->options_.shmName = "/brickray-ds-" + std::to_string(getpid()) + "-" + std::to_string(options.node);
  if (s->options_.shmName[0] != '/') s->options_.shmName = "/" + s->options_.shmName;
  if (s->options_.chunkCacheBytes == 0) s->options_.chunkCacheBytes = std::max<uint64_t>(options.cacheBytes / 4, 1 << 20);
  auto ms = zarr::openMultiscale(options.store);
  if (!ms) return ms.error();
  auto vols = describeLevels(*ms);
  if (!vols) return vols.error();
  s->group_ = ms->group;
  s->groupAttributesJson_ = ms->groupAttributesJson;
  uint64_t brickBytes = 0;
  std::vector<ChunkLevel> chunkLevels;
  for (size_t k = 0; k < ms->levels.size(); ++k) {
    auto reader = zarr::ArrayReader::open(ms->levels[k].path);
    if (!reader) return reader.error();
    auto l = std::make_unique<ServedLevel>();
    l->name = ms->levels[k].name;
    l->volume = (*vols)[k];
    l->reader.emplace(std::move(reader).value());
    l->metaJson = zarr::arrayMetaJson(l->reader->meta());
    l->assembler.emplace(l->reader->meta(), l->volume);
    l->keyBase = s->keys_;
    l->grids.resize(size_t(l->volume.info.timesteps));
    s->keys_ += l->assembler->keys();
    brickBytes = std::max<uint64_t>(brickBytes, l->assembler->brickBytes());
    chunkLevels.push_back({&*l->reader, &*l->assembler, l->keyBase, l->name, int(k)});
    s->levels_.push_back(std::move(l));
  }
  auto layout = segmentLayout(options.cacheBytes, brickBytes, uint64_t(s->keys_));
  if (!layout) return layout.error();
  auto seg = Segment::create(s->options_.shmName, *layout);
  if (!seg) return seg.error();
  s->segment_ = std::move(seg).value();
  s->slots_ = std::make_unique<SlotTable>(s->segment_, *s, options.pinWait);
  s->chunks_ = std::make_unique<ChunkSource>(std::move(chunkLevels), options.node, options.nodes, options.fetch,
                                             std::move(peerFetch), s->options_.chunkCacheBytes);
  DataServerCore* core = s.get();
  constexpr int kAheadThreads = 2;
  for (int i = 0; i < kAheadThreads; ++i) s->aheadThreads_.emplace_back([core] { core->aheadLoop(); });
  return s;
}

DataServerCore::~DataServerCore() {
  {
    std::lock_guard<std::mutex> lock(aheadMutex_);
    stopAhead_ = true;
  }
  aheadCv_.notify_all();
  for (std::thread& t : aheadThreads_) t.join();
}

void DataServerCore::loadAhead(std::vector<int64_t> keys) {
  if (!(options_.prefetchShare > 0.0)) return;  // loading ahead is off
  {
    std::lock_guard<std::mutex> lock(aheadMutex_);
    // Appended in order (taken from the front); the oldest go when the queue is long: they
    // belong to a view the user has left.
    ahead_.insert(ahead_.end(), keys.begin(), keys.end());
    constexpr size_t kMaxQueued = 1 << 14;
    if (ahead_.size() > kMaxQueued) ahead_.erase(ahead_.begin(), ahead_.end() - kMaxQueued);
  }
  aheadCv_.notify_all();
}

void DataServerCore::loadNow(std::vector<int64_t> keys) {
  {
    std::lock_guard<std::mutex> lock(aheadMutex_);
    now_.insert(now_.end(), keys.begin(), keys.end());
    constexpr size_t kMaxQueued = 1 << 14;
    if (now_.size() > kMaxQueued) now_.erase(now_.begin(), now_.end() - kMaxQueued);
  }
  aheadCv_.notify_all();
}

void DataServerCore::aheadLoop() {
  for (;;) {
    int64_t key;
    {
      std::unique_lock<std::mutex> lock(aheadMutex_);
      aheadCv_.wait(lock, [&] { return stopAhead_ || !ahead_.empty() || !now_.empty(); });
      if (stopAhead_) return;
      if (!now_.empty()) {
        key = now_.front();
        now_.pop_front();
        lock.unlock();
        // Errors are not reported here either: the exact pass of the frame names them.
        (void)slots_->load(key);
        continue;
      }
      key = ahead_.front();
      ahead_.pop_front();
    }
    // Errors are not reported here: the frame that needs the brick will load it and name them.
    auto r = slots_->prefetch(key, options_.prefetchShare);
    if (r.ok() && !*r) {
      // The share is full until workers use what was loaded ahead: keep the key and look
      // again shortly (the queue stays bounded; its oldest keys go first when it overflows).
      std::unique_lock<std::mutex> lock(aheadMutex_);
      ahead_.push_front(key);
      aheadCv_.wait_for(lock, std::chrono::milliseconds(20), [&] { return stopAhead_ || !now_.empty(); });
    }
  }
}

// Keys reach the loader checked against the segment's key count, so some level holds each.
ServedLevel& DataServerCore::locate(int64_t key, int64_t& local) const {
  return *levels_[size_t(chunks_->locate(key, local)->level)];
}

Result<std::vector<uint8_t>> DataServerCore::grid(int64_t t, bool& computed, int level) {
  if (level < 0 || level >= levelCount())
    return outOfRange("level " + std::to_string(level) + " is outside the store (0 … " + std::to_string(levelCount() - 1) +
                      ")");
  ServedLevel& l = *levels_[size_t(level)];
  if (t < 0 || t >= l.volume.info.timesteps)
    return outOfRange("time step " + std::to_string(t) + " is outside the dataset (0 … " +
                      std::to_string(l.volume.info.timesteps - 1) + ")");
  std::lock_guard<std::mutex> lock(gridMutex_);
  auto& slot = l.grids[size_t(t)];
  if (!slot) {
    bool c = false;
    auto g = storeGrid(*l.reader, l.volume, t, c);
    if (!g) return g.error();
    slot.emplace(g->serialize(), c);
  }
  computed = slot->second;
  return slot->first;
}

DataServerStats DataServerCore::stats() const {
  const SlotStats ss = slots_->stats();
  const ChunkStats cs = chunks_->stats();
  DataServerStats s;
  s.hits = ss.hits;
  s.misses = ss.misses;
  s.loads = ss.loads;
  s.evictions = ss.evictions;
  s.failedLoads = ss.failedLoads;
  s.reclaimedPins = ss.reclaimedPins;
  s.clients = ss.clients;
  s.slotsUsed = ss.slotsUsed;
  s.waitingForSlot = ss.waitingForSlot;
  s.prefetchLoads = ss.prefetchLoads;
  s.prefetchUsed = ss.prefetchUsed;
  s.prefetchSkipped = ss.prefetchSkipped;
  s.slots = segment_.slots();
  s.cacheBytes = uint64_t(segment_.slots()) * segment_.header().slotBytes;
  s.storeReads = cs.storeReads;
  s.storeBytes = cs.storeBytes;
  s.peerFetches = cs.peerFetches;
  s.bytesIn = cs.bytesIn;
  s.peerWaitMicros = cs.peerWaitMicros;
  s.peerServed = cs.peerServed;
  s.bytesOut = cs.bytesOut;
  s.node = options_.node;
  s.nodes = options_.nodes;
  for (int l = 0; l < std::min(levelCount(), kStatLevels); ++l) {
    const LevelCacheStats& x = ss.levels[l];
    s.levels.push_back({x.hits, x.misses, x.loads, x.evictions, uint64_t(x.slotsUsed) * segment_.header().slotBytes});
  }
  return s;
}

std::string formatStats(const DataServerStats& s) {
  auto n = [](uint64_t v) { return std::to_string(v); };
  return "node " + std::to_string(s.node) + "/" + std::to_string(s.nodes) + ": hits " + n(s.hits) + ", misses " +
         n(s.misses) + ", loads " + n(s.loads) + ", store reads " + n(s.storeReads) + " (" + n(s.storeBytes) +
 " B), peer fetches " + n(s.peerFetches) + " (" + n(s.bytesIn) + " B in, waited " +
         std::to_string(s.peerWaitMicros / 1000) + " ms), served to peers " + n(s.peerServed) +
         " (" + n(s.bytesOut) + " B out), evictions " + n(s.evictions) + ", failed loads " + n(s.failedLoads) +
         ", reclaimed pins " + n(s.reclaimedPins) + ", slots " + n(s.slotsUsed) + "/" + n(s.slots) + " (" +
         n(s.cacheBytes) + " B), clients " + n(s.clients) + ", waiting for a slot " + n(s.waitingForSlot) +
         ", prefetched " + n(s.prefetchLoads) + " (used " + n(s.prefetchUsed) + ", skipped " + n(s.prefetchSkipped) + ")";
}

Status DataServerCore::loadInterior(int64_t key, uint8_t* brick) {
  auto bytes = chunks_->get(key);
  if (!bytes) return bytes.error();
  int64_t local, t;
  Vec3l c;
  ServedLevel& l = locate(key, local);
  l.assembler->decompose(local, t, c);
  auto decoded = l.reader->decode(**bytes, zarr::chunkKey(l.assembler->chunkIndex(t, c)));
  if (!decoded) return decoded.error();
  l.assembler->fillInterior(t, c, decoded->data(), brick);
  return okStatus();
}

int DataServerCore::neighbours(int64_t key, int64_t out[7]) {
  int64_t local, t;
  Vec3l c, n[7];
  ServedLevel& l = locate(key, local);
  l.assembler->decompose(local, t, c);
  const int k = l.assembler->neighbours(c, n);
  for (int i = 0; i < k; ++i) out[i] = l.keyBase + l.assembler->key(t, n[i]);
  return k;
}

void DataServerCore::clearFaces(int64_t key, uint8_t* brick) {
  int64_t local;
  locate(key, local).assembler->clearFaces(brick);
}

void DataServerCore::copyFace(int64_t key, uint8_t* brick, int64_t neighbour, const uint8_t* neighbourBrick) {
  int64_t local, localN, t, tn;
  Vec3l c, n;
  ServedLevel& l = locate(key, local);
  locate(neighbour, localN);
  l.assembler->decompose(local, t, c);
  l.assembler->decompose(localN, tn, n);
  l.assembler->copyFace(c, brick, n, neighbourBrick);
}

// A brick of level k covers 8^k bricks' worth of the volume and serves every ray that is far
// enough away: it stays k more CLOCK sweeps than a level-0 brick of the same recency.
int DataServerCore::retention(int64_t key) {
  int64_t local;
  return chunks_->locate(key, local)->level;
}

}  // namespace brickray::dataserver
