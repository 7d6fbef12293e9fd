// The sample ceiling (sample_ceiling.h) for every Highway target; dispatched to the best one.
#include "worker/render/sample_ceiling.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <random>
#include <vector>

#if defined(__x86_64__) || defined(__i386__)
#include <x86intrin.h>
#endif

#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "worker/render/sample_ceiling.cpp"
#include "hwy/foreach_target.h"  // IWYU pragma: keep
#include "hwy/highway.h"

#ifndef BRICKRAY_SAMPLE_CEILING_RAYS
#define BRICKRAY_SAMPLE_CEILING_RAYS
namespace brickray::render {

// The rays of the ceiling loop: kSamples steps each, all inside the brick.
struct CeilingRays {
  static constexpr int kEdge = 64;      // cells per axis: 65³ voxels
  static constexpr int kSamples = 128;  // per ray, half a voxel apart: 64 voxels of path
  static constexpr int kRays = 2048;
  std::vector<float> o[3], d[3];  // per ray: start (voxel units) and step
};

}  // namespace brickray::render
#endif

HWY_BEFORE_NAMESPACE();
namespace brickray::render {
namespace HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

template <class V>
HWY_INLINE V CLerp(V a, V b, V t) {
  return hn::Add(a, hn::Mul(hn::Sub(b, a), t));
}

// The two x-neighbouring voxels of a row at element offsets `off`, as floats (one 32-bit
// gather for the narrow types, two for float).
template <class T, class D>
HWY_INLINE void CRowPair(D df, const uint8_t* base, hn::Vec<hn::RebindToSigned<D>> off, hn::Vec<D>& v0,
                         hn::Vec<D>& v1) {
  const hn::RebindToSigned<D> di;
  const hn::RebindToUnsigned<D> du;
  const auto* b32 = reinterpret_cast<const int32_t*>(base);
  if constexpr (sizeof(T) == 4) {
    const auto bytes = hn::ShiftLeft<2>(off);
    v0 = hn::BitCast(df, hn::GatherOffset(di, b32, bytes));
    v1 = hn::BitCast(df, hn::GatherOffset(di, b32, hn::Add(bytes, hn::Set(di, 4))));
  } else if constexpr (sizeof(T) == 2) {
    const auto w = hn::GatherOffset(di, b32, hn::ShiftLeft<1>(off));
    if constexpr (std::is_signed<T>::value) {
      v0 = hn::ConvertTo(df, hn::ShiftRight<16>(hn::ShiftLeft<16>(w)));
      v1 = hn::ConvertTo(df, hn::ShiftRight<16>(w));
    } else {
      const auto u = hn::BitCast(du, w);
      v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(u, hn::Set(du, 0xFFFFu))));
      v1 = hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<16>(u)));
    }
  } else {
    const auto u = hn::BitCast(du, hn::GatherOffset(di, b32, off));
    v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(u, hn::Set(du, 0xFFu))));
    v1 = hn::ConvertTo(df, hn::BitCast(di, hn::And(hn::ShiftRight<8>(u), hn::Set(du, 0xFFu))));
  }
}

template <class T>
HWY_INLINE double CeilingTyped(const uint8_t* voxels, const CeilingRays& rays, int64_t passes, int64_t& samples) {
  const hn::ScalableTag<float> df;
  const hn::RebindToSigned<decltype(df)> di;
  const int L = int(hn::Lanes(df));
  constexpr int E = CeilingRays::kEdge + 1;
  const auto sy = hn::Set(di, E), sz = hn::Set(di, E * E);
  auto sum = hn::Zero(df);
  for (int64_t pass = 0; pass < passes; ++pass) {
    for (int r = 0; r + L <= CeilingRays::kRays; r += L) {
      hn::Vec<decltype(df)> p[3], d[3];
      for (int a = 0; a < 3; ++a) {
        p[a] = hn::LoadU(df, rays.o[a].data() + r);
        d[a] = hn::LoadU(df, rays.d[a].data() + r);
      }
      for (int k = 0; k < CeilingRays::kSamples; ++k) {
        hn::Vec<decltype(df)> f[3];
        hn::Vec<decltype(di)> c[3];
        for (int a = 0; a < 3; ++a) {
          const auto fl = hn::Floor(p[a]);
          f[a] = hn::Sub(p[a], fl);
          c[a] = hn::ConvertTo(di, fl);
        }
        const auto off = hn::Add(c[0], hn::Add(hn::Mul(c[1], sy), hn::Mul(c[2], sz)));
        hn::Vec<decltype(df)> v0, v1, v2, v3, v4, v5, v6, v7;
        CRowPair<T>(df, voxels, off, v0, v1);
        CRowPair<T>(df, voxels, hn::Add(off, sy), v2, v3);
        CRowPair<T>(df, voxels, hn::Add(off, sz), v4, v5);
        CRowPair<T>(df, voxels, hn::Add(off, hn::Add(sy, sz)), v6, v7);
        const auto x00 = CLerp(v0, v1, f[0]), x10 = CLerp(v2, v3, f[0]);
        const auto x01 = CLerp(v4, v5, f[0]), x11 = CLerp(v6, v7, f[0]);
        sum = hn::Add(sum, CLerp(CLerp(x00, x10, f[1]), CLerp(x01, x11, f[1]), f[2]));
        for (int a = 0; a < 3; ++a) p[a] = hn::Add(p[a], d[a]);
      }
      samples += int64_t(L) * CeilingRays::kSamples;
    }
  }
  return double(hn::GetLane(hn::SumOfLanes(df, sum)));
}

double Ceiling(BrickType type, const uint8_t* voxels, const CeilingRays& rays, int64_t passes, int64_t& samples,
               int& lanes) {
  lanes = int(hn::Lanes(hn::ScalableTag<float>()));
  switch (type) {
    case BrickType::kUInt8: return CeilingTyped<uint8_t>(voxels, rays, passes, samples);
    case BrickType::kUInt16: return CeilingTyped<uint16_t>(voxels, rays, passes, samples);
    case BrickType::kInt16: return CeilingTyped<int16_t>(voxels, rays, passes, samples);
    case BrickType::kFloat32: break;
  }
  return CeilingTyped<float>(voxels, rays, passes, samples);
}

const char* TargetName() { return hwy::TargetName(HWY_TARGET); }

}  // namespace HWY_NAMESPACE
}  // namespace brickray::render
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
#include "common/transfer_function.h"
#include "worker/render/sample_kernels.h"
namespace brickray::render {

HWY_EXPORT(Ceiling);
HWY_EXPORT(TargetName);

uint64_t tscNow() {
#if defined(__x86_64__) || defined(__i386__)
  return __rdtsc();
#else
  return 0;
#endif
}

double tscHz() {
  static const double hz = [] {
    using Clock = std::chrono::steady_clock;
    const auto t0 = Clock::now();
    const uint64_t c0 = tscNow();
    while (Clock::now() - t0 < std::chrono::milliseconds(20)) {
    }
    const uint64_t c1 = tscNow();
    const double s = std::chrono::duration<double>(Clock::now() - t0).count();
    return c1 > c0 ? double(c1 - c0) / s : 0.0;
  }();
  return hz;
}

namespace {

std::vector<uint8_t> ceilingBrick(BrickType type) {
  constexpr int E = CeilingRays::kEdge + 1;
  const size_t elem = brickElementSize(type);
  std::vector<uint8_t> voxels(size_t(E) * E * E * elem + kBrickReadSlack + 64);
  // A smooth field with noise, in the type's range (the values do not change the cost).
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> noise(0.0f, 1.0f);
  for (int z = 0, i = 0; z < E; ++z)
    for (int y = 0; y < E; ++y)
      for (int x = 0; x < E; ++x, ++i) {
        const float v = 0.5f + 0.3f * std::sin(0.2f * float(x)) * std::cos(0.15f * float(y + z)) + 0.2f * noise(rng);
        switch (type) {
          case BrickType::kUInt8: voxels[size_t(i)] = uint8_t(v * 250.0f); break;
          case BrickType::kUInt16: {
            const uint16_t w = uint16_t(v * 60000.0f);
            std::memcpy(&voxels[size_t(i) * 2], &w, 2);
            break;
          }
          case BrickType::kInt16: {
            const int16_t w = int16_t((v - 0.5f) * 60000.0f);
            std::memcpy(&voxels[size_t(i) * 2], &w, 2);
            break;
          }
          case BrickType::kFloat32: std::memcpy(&voxels[size_t(i) * 4], &v, 4); break;
        }
      }
  return voxels;
}

CeilingRays ceilingRays() {
  std::mt19937 rng(11);
  // Rays: a random direction, half a voxel per step, started where all their samples stay at
  // least a 1e-3 voxel inside [0, edge) (so no clamp is needed).
  CeilingRays rays;
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const double len = 0.5 * (CeilingRays::kSamples - 1);
  for (int a = 0; a < 3; ++a) {
    rays.o[a].resize(CeilingRays::kRays);
    rays.d[a].resize(CeilingRays::kRays);
  }
  for (int r = 0; r < CeilingRays::kRays; ++r) {
    double dir[3], n = 0.0;
    do {
      n = 0.0;
      for (double& c : dir) {
        c = 2.0 * u(rng) - 1.0;
        n += c * c;
      }
    } while (n < 1e-3 || n > 1.0);
    n = std::sqrt(n);
    for (int a = 0; a < 3; ++a) {
      const double step = 0.5 * dir[a] / n, span = std::abs(step) * (CeilingRays::kSamples - 1);
      const double lo = 1e-3 + (step < 0 ? span : 0.0), hi = CeilingRays::kEdge - 1e-3 - (step > 0 ? span : 0.0);
      rays.o[a][size_t(r)] = float(lo + (hi - lo) * u(rng));
      rays.d[a][size_t(r)] = float(step);
    }
  }
  (void)len;
  return rays;
}

}  // namespace

CeilingFigures measureSampleCeiling(BrickType type, double seconds) {
  const std::vector<uint8_t> voxels = ceilingBrick(type);
  const CeilingRays rays = ceilingRays();
  CeilingFigures out;
  out.target = HWY_DYNAMIC_DISPATCH(TargetName)();
  // One untimed pass (caches, frequency), then passes until the time is spent.
  int64_t warm = 0;
  out.checksum = HWY_DYNAMIC_DISPATCH(Ceiling)(type, voxels.data(), rays, 1, warm, out.lanes);
  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  const uint64_t c0 = tscNow();
  int64_t passes = 0;
  do {
    out.checksum += HWY_DYNAMIC_DISPATCH(Ceiling)(type, voxels.data(), rays, 4, out.samples, out.lanes);
    passes += 4;
  } while (std::chrono::duration<double>(Clock::now() - t0).count() < seconds);
  out.tscTicks = double(tscNow() - c0);
  out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  out.tscHz = tscHz();
  return out;
}

CeilingFigures measureDvrLoop(BrickType type, double seconds) {
  const std::vector<uint8_t> voxels = ceilingBrick(type);
  const CeilingRays rays = ceilingRays();
  // A transfer function over the brick's values with a few ramps (the embryo benchmark's shape),
  // opacity low enough that no ray saturates.
  const double hi = type == BrickType::kUInt8 ? 250.0 : type == BrickType::kFloat32 ? 1.0 : 60000.0;
  const double lo = type == BrickType::kInt16 ? -30000.0 : 0.0;
  auto cm = TransferFunction::builtinColormap("viridis", lo, hi, "ceiling");
  std::vector<TfOpacityPoint> op = {{lo + 0.2 * (hi - lo), 0.0f}, {lo + 0.5 * (hi - lo), 0.02f}, {hi, 0.05f}};
  auto tf = TransferFunction::create(std::move(cm).value(), op, "ceiling");
  const DvrClassifier cl(*tf, 0.5);
  constexpr int E = CeilingRays::kEdge + 1;
  CeilingFigures out;
  out.target = HWY_DYNAMIC_DISPATCH(TargetName)();
  out.lanes = kPacketLanes;
  auto pass = [&](int64_t& samples, double& checksum) {
    for (int r = 0; r + kPacketLanes <= CeilingRays::kRays; r += kPacketLanes) {
      StreamLanes sl;
      sl.type = type;
      sl.dt = 0.5;
      for (int i = 0; i < kPacketLanes; ++i) {
        sl.addr[i] = int64_t(reinterpret_cast<intptr_t>(voxels.data()));
        sl.strideY[i] = E;
        sl.strideZ[i] = E * E;
        for (int a = 0; a < 3; ++a) {
          sl.pA[a][i] = rays.o[a][size_t(r + i)];
          sl.dF[a][i] = rays.d[a][size_t(r + i)];
          sl.lo[a][i] = 0;
          sl.hi[a][i] = CeilingRays::kEdge - 1;
        }
        sl.kA[i] = 0;
        sl.k[i] = 0;
        sl.kEnd[i] = CeilingRays::kSamples;
        sl.transmittance[i] = 1.0f;
        sl.depth[i] = std::numeric_limits<double>::infinity();
      }
      dvrStream(sl, cl, kPacketLanes);
      samples += sl.taken;
      for (int i = 0; i < kPacketLanes; ++i) checksum += sl.color[0][i] + sl.transmittance[i];
    }
  };
  int64_t warm = 0;
  pass(warm, out.checksum);
  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  const uint64_t c0 = tscNow();
  do {
    for (int p = 0; p < 4; ++p) pass(out.samples, out.checksum);
  } while (std::chrono::duration<double>(Clock::now() - t0).count() < seconds);
  out.tscTicks = double(tscNow() - c0);
  out.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  out.tscHz = tscHz();
  return out;
}

}  // namespace brickray::render
#endif  // HWY_ONCE
