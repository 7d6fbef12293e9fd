#include "dataserver/data_server.h"

#include <unistd.h>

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
  auto reader = zarr::ArrayReader::open(options.store);
  if (!reader) return reader.error();
  auto vol = describeStore(reader->meta(), options.store);
  if (!vol) return vol.error();
  s->volume_ = *vol;
  s->reader_.emplace(std::move(reader).value());
  s->metaJson_ = zarr::arrayMetaJson(s->reader_->meta());
  s->assembler_.emplace(s->reader_->meta(), s->volume_);
  auto layout = segmentLayout(options.cacheBytes, s->assembler_->brickBytes(), uint64_t(s->assembler_->keys()));
  if (!layout) return layout.error();
  auto seg = Segment::create(s->options_.shmName, *layout);
  if (!seg) return seg.error();
  s->segment_ = std::move(seg).value();
  s->slots_ = std::make_unique<SlotTable>(s->segment_, *s, options.pinWait);
  s->chunks_ = std::make_unique<ChunkSource>(*s->reader_, *s->assembler_, options.node, options.nodes, options.fetch,
                                             std::move(peerFetch), s->options_.chunkCacheBytes);
  s->grids_.resize(size_t(vol->info.timesteps));
  return s;
}

Result<std::vector<uint8_t>> DataServerCore::grid(int64_t t, bool& computed) {
  if (t < 0 || t >= volume_.info.timesteps)
    return outOfRange("time step " + std::to_string(t) + " is outside the dataset (0 … " +
                      std::to_string(volume_.info.timesteps - 1) + ")");
  std::lock_guard<std::mutex> lock(gridMutex_);
  auto& slot = grids_[size_t(t)];
  if (!slot) {
    bool c = false;
    auto g = storeGrid(*reader_, volume_, t, c);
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
  s.slots = segment_.slots();
  s.cacheBytes = uint64_t(segment_.slots()) * segment_.header().slotBytes;
  s.storeReads = cs.storeReads;
  s.storeBytes = cs.storeBytes;
  s.peerFetches = cs.peerFetches;
  s.bytesIn = cs.bytesIn;
  s.peerServed = cs.peerServed;
  s.bytesOut = cs.bytesOut;
  s.node = options_.node;
  s.nodes = options_.nodes;
  return s;
}

std::string formatStats(const DataServerStats& s) {
  auto n = [](uint64_t v) { return std::to_string(v); };
  return "node " + std::to_string(s.node) + "/" + std::to_string(s.nodes) + ": hits " + n(s.hits) + ", misses " +
         n(s.misses) + ", loads " + n(s.loads) + ", store reads " + n(s.storeReads) + " (" + n(s.storeBytes) +
         " B), peer fetches " + n(s.peerFetches) + " (" + n(s.bytesIn) + " B in), served to peers " + n(s.peerServed) +
         " (" + n(s.bytesOut) + " B out), evictions " + n(s.evictions) + ", failed loads " + n(s.failedLoads) +
         ", reclaimed pins " + n(s.reclaimedPins) + ", slots " + n(s.slotsUsed) + "/" + n(s.slots) + " (" +
         n(s.cacheBytes) + " B), clients " + n(s.clients) + ", waiting for a slot " + n(s.waitingForSlot);
}

Status DataServerCore::loadInterior(int64_t key, uint8_t* brick) {
  auto bytes = chunks_->get(key);
  if (!bytes) return bytes.error();
  int64_t t;
  Vec3l c;
  assembler_->decompose(key, t, c);
  auto decoded = reader_->decode(**bytes, zarr::chunkKey(assembler_->chunkIndex(t, c)));
  if (!decoded) return decoded.error();
  assembler_->fillInterior(t, c, decoded->data(), brick);
  return okStatus();
}

int DataServerCore::neighbours(int64_t key, int64_t out[7]) {
  int64_t t;
  Vec3l c, n[7];
  assembler_->decompose(key, t, c);
  const int k = assembler_->neighbours(c, n);
  for (int i = 0; i < k; ++i) out[i] = assembler_->key(t, n[i]);
  return k;
}

void DataServerCore::copyFace(int64_t key, uint8_t* brick, int64_t neighbour, const uint8_t* neighbourBrick) {
  int64_t t, tn;
  Vec3l c, n;
  assembler_->decompose(key, t, c);
  assembler_->decompose(neighbour, tn, n);
  assembler_->copyFace(c, brick, n, neighbourBrick);
}

}  // namespace brickray::dataserver
