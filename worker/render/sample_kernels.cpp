// The sample kernels for every Highway target; dispatched per call to the best one the CPU has.
#include "worker/render/sample_kernels.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "worker/render/sample_kernels.cpp"
#include "hwy/foreach_target.h"  // IWYU pragma: keep
#include "hwy/highway.h"

HWY_BEFORE_NAMESPACE();
namespace brickray::render {
namespace HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

// A batch is one full vector of floats (16 on AVX-512, 8 on AVX2).
using DF = hn::ScalableTag<float>;
using DFI = hn::RebindToSigned<DF>;

template <class V>
HWY_INLINE V Lerp(V a, V b, V t) {
  return hn::Add(a, hn::Mul(hn::Sub(b, a), t));  // a + (b − a)·t, rounded twice (the classifier's)
}
// The interpolation's lerp, exact at both ends: a·(1 − t) + b·t (lerpExact).
template <class D>
HWY_INLINE hn::Vec<D> LerpExact(D d, hn::Vec<D> a, hn::Vec<D> b, hn::Vec<D> t) {
  return hn::Add(hn::Mul(a, hn::Sub(hn::Set(d, 1.0f), t)), hn::Mul(b, t));
}

// The two x-neighbouring voxels (c, c + 1) of a row, as floats, from the 32-bit words at the
// row's first voxel: w0, and for float voxels also the next word w1 (narrow types: both voxels
// are in w0; uint8 reads two bytes past the pair, the brick's read slack).
template <class T, class D>
HWY_INLINE void RowPairFrom(D df, hn::Vec<hn::RebindToUnsigned<D>> w0, hn::Vec<hn::RebindToUnsigned<D>> w1,
                            hn::Vec<D>& v0, hn::Vec<D>& v1) {
  const hn::RebindToSigned<D> di;
  const hn::RebindToUnsigned<D> du;
  if constexpr (sizeof(T) == 4) {
    v0 = hn::BitCast(df, w0);
    v1 = hn::BitCast(df, w1);
  } else if constexpr (sizeof(T) == 2) {
    if constexpr (std::is_signed<T>::value) {
      const auto w = hn::BitCast(di, w0);
      v0 = hn::ConvertTo(df, hn::ShiftRight<16>(hn::ShiftLeft<16>(w)));
      v1 = hn::ConvertTo(df, hn::ShiftRight<16>(w));
    } else {
      v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(w0, hn::Set(du, 0xFFFFu))));
      v1 = hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<16>(w0)));
    }
  } else {
    v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(w0, hn::Set(du, 0xFFu))));
    v1 = hn::ConvertTo(df, hn::BitCast(di, hn::And(hn::ShiftRight<8>(w0), hn::Set(du, 0xFFu))));
  }
}

// Rows of one view: lanes at element offsets `off` from its voxel 0.
struct ViewRows {
  const uint8_t* base;
  template <class T, class D>
  HWY_INLINE void operator()(D df, hn::Vec<hn::RebindToSigned<D>> off, hn::Vec<D>& v0, hn::Vec<D>& v1) const {
    const hn::RebindToSigned<D> di;
    const hn::RebindToUnsigned<D> du;
    const auto* b32 = reinterpret_cast<const int32_t*>(base);
    const auto bytes = hn::ShiftLeft<sizeof(T) == 4 ? 2 : sizeof(T) == 2 ? 1 : 0>(off);
    const auto w0 = hn::BitCast(du, hn::GatherOffset(di, b32, bytes));
    const auto w1 = sizeof(T) == 4 ? hn::BitCast(du, hn::GatherOffset(di, b32, hn::Add(bytes, hn::Set(di, 4)))) : w0;
    RowPairFrom<T>(df, w0, w1, v0, v1);
  }
};

#if HWY_TARGET != HWY_SCALAR
// Rows of a view per lane: lane i at element offset off[i] from address addr[i] (the lanes'
// views lie anywhere in memory): one 64-bit load per lane holds the pair for every type.
template <class D>
struct LaneRows {
  using D64 = hn::Repartition<int64_t, D>;
  hn::Vec<D64> addr[2];  // lanes [0, L/2) and [L/2, L)
  template <class T>
  HWY_INLINE void operator()(D df, hn::Vec<hn::RebindToSigned<D>> off, hn::Vec<D>& v0, hn::Vec<D>& v1) const {
    const hn::RebindToSigned<D> di;
    const hn::RebindToUnsigned<D> du;
    const hn::Half<decltype(di)> dih;
    const D64 d64;
    const auto bytes = hn::ShiftLeft<sizeof(T) == 4 ? 2 : sizeof(T) == 2 ? 1 : 0>(off);
    const auto* none = static_cast<const int64_t*>(nullptr);
    const auto g0 = hn::GatherOffset(d64, none, hn::Add(addr[0], hn::PromoteTo(d64, hn::LowerHalf(dih, bytes))));
    const auto g1 = hn::GatherOffset(d64, none, hn::Add(addr[1], hn::PromoteTo(d64, hn::UpperHalf(dih, bytes))));
    const auto w0 = hn::ConcatEven(du, hn::BitCast(du, g1), hn::BitCast(du, g0));
    const auto w1 = hn::ConcatOdd(du, hn::BitCast(du, g1), hn::BitCast(du, g0));
    RowPairFrom<T>(df, w0, w1, v0, v1);
  }
};
#endif

// The trilinear interpolant of the cells at element offsets `off` (strides per lane), at local
// coordinates f, reading rows through `rows` (ViewRows or LaneRows).
template <class T, class D, class Rows>
HWY_INLINE hn::Vec<D> InterpolateAt(D df, const Rows& rows, hn::Vec<hn::RebindToSigned<D>> off,
                                     hn::Vec<hn::RebindToSigned<D>> sy, hn::Vec<hn::RebindToSigned<D>> sz,
                                     hn::Vec<D> f[3]) {
  hn::Vec<D> v0, v1, v2, v3, v4, v5, v6, v7;
  rows.template operator()<T>(df, off, v0, v1);
  rows.template operator()<T>(df, hn::Add(off, sy), v2, v3);
  rows.template operator()<T>(df, hn::Add(off, sz), v4, v5);
  rows.template operator()<T>(df, hn::Add(off, hn::Add(sy, sz)), v6, v7);
  const auto x00 = LerpExact(df, v0, v1, f[0]), x10 = LerpExact(df, v2, v3, f[0]);
  const auto x01 = LerpExact(df, v4, v5, f[0]), x11 = LerpExact(df, v6, v7, f[0]);
  return LerpExact(df, LerpExact(df, x00, x10, f[1]), LerpExact(df, x01, x11, f[1]), f[2]);
}

// The same from cell coordinates relative to the view's voxel 0, one view for all lanes.
template <class T, class D>
HWY_INLINE hn::Vec<D> Interpolate(D df, const uint8_t* voxels, int32_t strideY, int32_t strideZ,
                                   hn::Vec<hn::RebindToSigned<D>> c[3], hn::Vec<D> f[3]) {
  const hn::RebindToSigned<D> di;
  const auto sy = hn::Set(di, strideY), sz = hn::Set(di, strideZ);
  const auto off = hn::Add(c[0], hn::Add(hn::Mul(c[1], sy), hn::Mul(c[2], sz)));
  return InterpolateAt<T>(df, ViewRows{voxels}, off, sy, sz, f);
}

// The cells and local coordinates of a vector of samples with indices j from the anchor
// (BoxRay's rule, lane by lane).
template <class D>
HWY_INLINE void BoxCells(D df, hn::Vec<hn::RebindToSigned<D>> j, const hn::Vec<D> pA[3], const hn::Vec<D> dF[3],
                         const hn::Vec<hn::RebindToSigned<D>> lo[3], const hn::Vec<hn::RebindToSigned<D>> hi[3],
                         hn::Vec<hn::RebindToSigned<D>> c[3], hn::Vec<D> f[3]) {
  const hn::RebindToSigned<D> di;
  const auto jf = hn::ConvertTo(df, j);
  const auto zero = hn::Zero(df), one = hn::Set(df, 1.0f);
  const auto q = hn::Set(df, 4096.0f), invQ = hn::Set(df, kLocalQuantum);
  for (int a = 0; a < 3; ++a) {
    const auto p = hn::Add(pA[a], hn::Mul(jf, dF[a]));
    c[a] = hn::Min(hn::Max(hn::ConvertTo(di, hn::Floor(p)), lo[a]), hi[a]);
    f[a] = hn::Mul(hn::Round(hn::Mul(hn::Min(hn::Max(hn::Sub(p, hn::ConvertTo(df, c[a])), zero), one), q)), invQ);
  }
}

// The interpolant at the batch of samples k, k+1, ... (one full vector; lanes past the run's end
// sample on, clamped to the box: inside the brick).
template <class T>
HWY_INLINE hn::Vec<DF> SampleBatch(const SampleRun& r, int64_t k) {
  const DF df;
  const DFI di;
  hn::Vec<DF> pA[3], dF[3], f[3];
  hn::Vec<DFI> lo[3], hi[3], c[3];
  for (int a = 0; a < 3; ++a) {
    pA[a] = hn::Set(df, r.box.pA[a]);
    dF[a] = hn::Set(df, r.box.dF[a]);
    lo[a] = hn::Set(di, r.box.lo[a]);
    hi[a] = hn::Set(di, r.box.hi[a]);
  }
  const auto j = hn::Add(hn::Set(di, int32_t(k - r.box.kA)), hn::Iota(di, 0));
  BoxCells(df, j, pA, dF, lo, hi, c, f);
  return Interpolate<T>(df, r.voxels, r.strideY, r.strideZ, c, f);
}

// The classifier's table lookups (DvrClassifier): a value's position between the nodes, its two
// nodes per channel, the lerp; NaN classifies as nothing (all four channels zero). The two nodes
// come as one 64-bit pair per lane (Tables::pairs) where the target has 64-bit gathers.
template <class D>
struct TableClassifier {
  const DvrClassifier::Tables& t;
  HWY_INLINE void operator()(hn::Vec<D> v, hn::Vec<D> out[4]) const {
    const D df;
    const hn::RebindToSigned<D> di;
    const auto nan = hn::IsNaN(v);
    auto x = hn::Mul(hn::Sub(v, hn::Set(df, t.x0)), hn::Set(df, t.scale));
    x = hn::IfThenZeroElse(nan, x);
    x = hn::Min(hn::Max(x, hn::Zero(df)), hn::Set(df, t.last));
    const auto i = hn::ConvertTo(di, x);  // x ≥ 0: truncation is floor
    const auto w = hn::Sub(x, hn::ConvertTo(df, i));
#if HWY_TARGET != HWY_SCALAR
    {
      const hn::RebindToUnsigned<D> du;
      const hn::Half<decltype(di)> dih;
      const hn::Repartition<int64_t, D> d64;
      const auto i0 = hn::PromoteTo(d64, hn::LowerHalf(dih, i)), i1 = hn::PromoteTo(d64, hn::UpperHalf(dih, i));
      for (int c = 0; c < 4; ++c) {
        const auto* p64 = reinterpret_cast<const int64_t*>(t.pairs[c].data());
        const auto g0 = hn::BitCast(du, hn::GatherIndex(d64, p64, i0));
        const auto g1 = hn::BitCast(du, hn::GatherIndex(d64, p64, i1));
        const auto y0 = hn::BitCast(df, hn::ConcatEven(du, g1, g0)), y1 = hn::BitCast(df, hn::ConcatOdd(du, g1, g0));
        out[c] = hn::IfThenZeroElse(nan, Lerp(y0, y1, w));
      }
      return;
    }
#endif
    const auto i1 = hn::Add(i, hn::Set(di, 1));
    for (int c = 0; c < 4; ++c) {
      const float* tab = t.c[c].data();
      const auto y0 = hn::GatherIndex(df, tab, i);
      const auto y1 = hn::GatherIndex(df, tab, i1);
      out[c] = hn::IfThenZeroElse(nan, Lerp(y0, y1, w));
    }
  }
};

// Calls batch(kb, values, n) for the batches of samples kb, kb + 1, ... (one full vector each,
// n of them in [k, kEnd)) from k on, while it returns true.
template <class T, class F>
HWY_INLINE void ForSampleBatches(const SampleRun& r, int64_t k, int64_t kEnd, F&& batch) {
  const int64_t B = int64_t(hn::Lanes(DF()));
  for (int64_t kb = k; kb < kEnd; kb += B)
    if (!batch(kb, SampleBatch<T>(r, kb), int(std::min(B, kEnd - kb)))) return;
}

template <class T>
HWY_INLINE void DvrSamples(const SampleRun& r, const TableClassifier<DF>& classify, int64_t k, int64_t kEnd,
                           RunState& st) {
  const DF df;
  HWY_ALIGN float v[hn::MaxLanes(df)], ch[4][hn::MaxLanes(df)];
  const double tEntry = st.tEntry, dt = r.dt;
  Vec3f color = st.color;
  float trans = st.transmittance;
  ForSampleBatches<T>(r, k, kEnd, [&](int64_t kb, hn::Vec<DF> vv, int n) {
    hn::Vec<DF> out[4];
    classify(vv, out);
    hn::Store(vv, df, v);
    for (int c = 0; c < 4; ++c) hn::Store(out[c], df, ch[c]);
    // In order, without branches on the data: a sample of zero opacity composites exactly
    // nothing (C + 0·T = C, T·(1 − 0) = T), so it needs no test.
    for (int i = 0; i < n; ++i) {
      const bool finite = !st.checkFinite || std::isfinite(v[i]);
      st.taken += finite;
      const float a = finite ? ch[0][i] : 0.0f;
      const Vec3f ac = finite ? Vec3f{ch[1][i], ch[2][i], ch[3][i]} : Vec3f{0, 0, 0};
      if (st.depth == std::numeric_limits<double>::infinity() && a > 0.0f)
        st.depth = tEntry + (double(kb + i) + r.u) * dt;
      color += ac * trans;
      trans *= 1.0f - a;
      if (st.early && trans <= st.ertT) {
        st.done = true;
        return false;
      }
    }
    return true;
  });
  st.color = color;
  st.transmittance = trans;
}

// Calls f(T{}) with the voxel type of t.
template <class F>
HWY_INLINE void ForVoxelType(BrickType t, F&& f) {
  switch (t) {
    case BrickType::kUInt8: f(uint8_t{}); break;
    case BrickType::kUInt16: f(uint16_t{}); break;
    case BrickType::kInt16: f(int16_t{}); break;
    case BrickType::kFloat32: f(float{}); break;
  }
}

void DvrRun(const SampleRun& r, const DvrClassifier& c, int64_t k, int64_t kEnd, RunState& st) {
  const TableClassifier<DF> cl{c.tables()};
  ForVoxelType(r.type, [&](auto t) { DvrSamples<decltype(t)>(r, cl, k, kEnd, st); });
}

template <class T>
HWY_INLINE void ExtremumTyped(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  const DF df;
  HWY_ALIGN float v[hn::MaxLanes(df)];
  ForSampleBatches<T>(r, k, kEnd, [&](int64_t kb, hn::Vec<DF> vv, int n) {
    // Nothing in this batch can beat the extremum or tie it: pass it (ties are rare but need
    // their depth test).
    if (st.any && !st.checkFinite) {
      const auto e = hn::Set(df, st.extremum);
      const auto beat = st.isMax ? hn::Ge(vv, e) : hn::Le(vv, e);
      if (hn::AllFalse(df, hn::And(beat, hn::FirstN(df, size_t(n))))) {
        st.taken += n;
        return true;
      }
    }
    hn::Store(vv, df, v);
    for (int i = 0; i < n; ++i) {
      const float val = v[i];
      if (st.checkFinite && !std::isfinite(val)) continue;
      ++st.taken;
      // The extremum and, among equal values, the nearest: the same whatever order the leaves
      // come in.
      const double t = st.tEntry + (double(kb + i) + r.u) * r.dt;
      if (!st.any || (st.isMax ? val > st.extremum : val < st.extremum) || (val == st.extremum && t < st.depth)) {
        st.extremum = val;
        st.any = true;
        st.depth = t;
      }
    }
    return true;
  });
}

void ExtremumRun(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  ForVoxelType(r.type, [&](auto t) { ExtremumTyped<decltype(t)>(r, k, kEnd, st); });
}

template <class T>
HWY_INLINE void XrayTyped(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  const DF df;
  HWY_ALIGN float v[hn::MaxLanes(df)];
  ForSampleBatches<T>(r, k, kEnd, [&](int64_t kb, hn::Vec<DF> vv, int n) {
    hn::Store(vv, df, v);
    for (int i = 0; i < n; ++i) {
      if (st.checkFinite && !std::isfinite(v[i])) continue;
      ++st.taken;
      const double mu = st.muScale * (double(v[i]) - st.valueOffset);
      if (mu > 0.0) {
        if (st.depth == std::numeric_limits<double>::infinity()) st.depth = st.tEntry + (double(kb + i) + r.u) * r.dt;
        st.optical += mu * r.dt;
      }
    }
    return true;
  });
}

void XrayRun(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  ForVoxelType(r.type, [&](auto t) { XrayTyped<decltype(t)>(r, k, kEnd, st); });
}

// ------------------------------------------------------------------------------------------
// Streams: lanes are rays.

#if HWY_TARGET == HWY_SCALAR
// The scalar target runs a stream one lane at a time through the single-ray kernels (the same
// operations per sample): for each live lane, fill(i, state) sets the mode's state, run(...)
// takes the lane's samples, drain(i, state) stores the state back. Every live lane runs to the
// end of its run, so all come back idle.
template <class Fill, class Run, class Drain>
HWY_INLINE void EachLaneAlone(StreamLanes& sl, bool laneDepths, Fill&& fill, Run&& run, Drain&& drain) {
  for (int i = 0; i < kPacketLanes; ++i) {
    if (sl.k[i] >= sl.kEnd[i] || (sl.done >> i & 1)) continue;
    SampleRun r;
    r.voxels = reinterpret_cast<const uint8_t*>(sl.addr[i]);
    r.type = sl.type;
    r.strideY = sl.strideY[i];
    r.strideZ = sl.strideZ[i];
    for (int a = 0; a < 3; ++a) {
      r.box.pA[a] = sl.pA[a][i];
      r.box.dF[a] = sl.dF[a][i];
      r.box.lo[a] = sl.lo[a][i];
      r.box.hi[a] = sl.hi[a][i];
    }
    r.box.kA = sl.kA[i];
    // Depths from the lane's entry (dvr, xray) or as sample indices: t = 0 + (k + 0)·1 (mip).
    r.u = laneDepths ? sl.u[i] : 0.0;
    r.dt = laneDepths ? sl.dt : 1.0;
    RunState st;
    st.tEntry = laneDepths ? sl.tEntry[i] : 0.0;
    st.checkFinite = sl.checkFinite;
    fill(i, st);
    run(r, sl.k[i], sl.kEnd[i], st);
    drain(i, st);
    sl.taken += st.taken;
    sl.k[i] = sl.kEnd[i];
  }
}

template <class T>
HWY_INLINE void DvrStreamTyped(StreamLanes& sl, const DvrClassifier& c, int) {
  const TableClassifier<DF> cl{c.tables()};
  EachLaneAlone(
      sl, true,
      [&](int i, RunState& st) {
        st.early = sl.early;
        st.ertT = sl.ertT;
        st.color = {sl.color[0][i], sl.color[1][i], sl.color[2][i]};
        st.transmittance = sl.transmittance[i];
        st.depth = sl.depth[i];
      },
      [&](const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) { DvrSamples<T>(r, cl, k, kEnd, st); },
      [&](int i, const RunState& st) {
        sl.color[0][i] = st.color.x;
        sl.color[1][i] = st.color.y;
        sl.color[2][i] = st.color.z;
        sl.transmittance[i] = st.transmittance;
        sl.depth[i] = st.depth;
        if (st.done) sl.done |= 1u << i;
      });
}

template <class T>
HWY_INLINE void ExtremumStreamTyped(StreamLanes& sl, int) {
  EachLaneAlone(
      sl, false,
      [&](int i, RunState& st) {
        st.isMax = sl.isMax;
        st.any = sl.any >> i & 1;
        st.extremum = sl.extremum[i];
        st.depth = double(sl.kExtremum[i]);
      },
      [&](const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) { ExtremumTyped<T>(r, k, kEnd, st); },
      [&](int i, const RunState& st) {
        sl.extremum[i] = st.extremum;
        sl.kExtremum[i] = int32_t(st.depth);
        sl.any = st.any ? sl.any | 1u << i : sl.any & ~(1u << i);
      });
}

template <class T>
HWY_INLINE void XrayStreamTyped(StreamLanes& sl, int) {
  EachLaneAlone(
      sl, true,
      [&](int i, RunState& st) {
        st.muScale = sl.muScale;
        st.valueOffset = sl.valueOffset;
        st.optical = sl.optical[i];
        st.depth = sl.depth[i];
      },
      [&](const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) { XrayTyped<T>(r, k, kEnd, st); },
      [&](int i, const RunState& st) {
        sl.optical[i] = st.optical;
        sl.depth[i] = st.depth;
      });
}
#else
using DP = hn::CappedTag<float, kPacketLanes>;
using DPI = hn::RebindToSigned<DP>;

// Lanes base .. base + Lanes(DP) − 1 as a mask, from a stream's per-lane bits (done, any).
HWY_INLINE hn::Mask<DPI> LaneBits(uint32_t bits, int base) {
  const DPI dpi;
  HWY_ALIGN int32_t lanes[hn::MaxLanes(dpi)];
  for (int i = 0; i < int(hn::Lanes(dpi)); ++i) lanes[i] = (bits >> (base + i) & 1) ? -1 : 0;
  return hn::Lt(hn::Load(dpi, lanes), hn::Zero(dpi));
}
// The bits of lanes base .. base + Lanes(DP) − 1 set from a mask.
HWY_INLINE uint32_t SetLaneBits(uint32_t bits, int base, hn::Mask<DPI> m) {
  const DPI dpi;
  HWY_ALIGN int32_t lanes[hn::MaxLanes(dpi)];
  hn::Store(hn::VecFromMask(dpi, m), dpi, lanes);
  for (int i = 0; i < int(hn::Lanes(dpi)); ++i)
    bits = lanes[i] ? bits | 1u << (base + i) : bits & ~(1u << (base + i));
  return bits;
}

// The sampling of lanes base .. base + Lanes(DP) − 1: each lane's region (strides, anchor, clamp
// box) and its rows, as 32-bit element offsets from lane 0's region origin when every lane's view
// lies within ±2^30 bytes of it (kNear), else each lane's 64-bit address. Every lane's state is a
// valid run's (StreamLanes), so idle lanes read cells of their own box: positions are clamped to
// it.
template <class T, bool kNear>
struct LaneSampler {
  hn::Vec<DPI> sy, sz, kA, lo[3], hi[3], org;
  hn::Vec<DP> pA[3], dF[3];
  const uint8_t* origin;
  LaneRows<DP> rows;
  HWY_INLINE LaneSampler(const StreamLanes& sl, int base) {
    const DP dp;
    const DPI dpi;
    sy = hn::LoadU(dpi, sl.strideY + base);
    sz = hn::LoadU(dpi, sl.strideZ + base);
    kA = hn::LoadU(dpi, sl.kA + base);
    for (int a = 0; a < 3; ++a) {
      pA[a] = hn::LoadU(dp, sl.pA[a] + base);
      dF[a] = hn::LoadU(dp, sl.dF[a] + base);
      lo[a] = hn::LoadU(dpi, sl.lo[a] + base);
      hi[a] = hn::LoadU(dpi, sl.hi[a] + base);
    }
    origin = reinterpret_cast<const uint8_t*>(sl.addr[base]);
    org = hn::Zero(dpi);
    if constexpr (kNear) {
      HWY_ALIGN int32_t o32[hn::MaxLanes(dp)];
      for (int i = 0; i < int(hn::Lanes(dp)); ++i)
        o32[i] = int32_t((sl.addr[base + i] - sl.addr[base]) / int64_t(sizeof(T)));
      org = hn::Load(dpi, o32);
    } else {
      const hn::Repartition<int64_t, DP> d64;
      rows.addr[0] = hn::LoadU(d64, sl.addr + base);
      rows.addr[1] = hn::LoadU(d64, sl.addr + base + hn::Lanes(d64));
    }
  }
  // The lanes' samples k (indices in their runs).
  HWY_INLINE hn::Vec<DP> operator()(hn::Vec<DPI> k) const {
    const DP dp;
    hn::Vec<DP> f[3];
    hn::Vec<DPI> c[3];
    BoxCells(dp, hn::Sub(k, kA), pA, dF, lo, hi, c, f);
    // The cell's offset in elements from the lane's region origin.
    const auto off = hn::Add(c[0], hn::Add(hn::Mul(c[1], sy), hn::Mul(c[2], sz)));
    if constexpr (kNear) return InterpolateAt<T>(dp, ViewRows{origin}, hn::Add(org, off), sy, sz, f);
    else return InterpolateAt<T>(dp, rows, off, sy, sz, f);
  }
};

// The depths of the lanes' first contributions (dvr, xray): lanes whose depth is not yet set.
struct FirstDepths {
  hn::Mask<DP> unset;
  HWY_INLINE FirstDepths(const StreamLanes& sl, int base) {
    const DP dp;
    HWY_ALIGN float lanesF[hn::MaxLanes(dp)];
    for (int i = 0; i < int(hn::Lanes(dp)); ++i)
      lanesF[i] = sl.depth[base + i] == std::numeric_limits<double>::infinity() ? 1.0f : 0.0f;
    unset = hn::Gt(hn::Load(dp, lanesF), hn::Zero(dp));
  }
  // Lanes of `contributes` whose depth is unset get t = tEntry + (k + u)·dt (once per ray: the
  // test is a mask).
  HWY_INLINE void record(StreamLanes& sl, int base, hn::Mask<DP> contributes, hn::Vec<DPI> k) {
    const DP dp;
    const DPI dpi;
    const auto first = hn::And(unset, contributes);
    if (hn::AllFalse(dp, first)) return;
    HWY_ALIGN int32_t firstLanes[hn::MaxLanes(dp)], kLanes[hn::MaxLanes(dp)];
    hn::Store(hn::VecFromMask(dpi, hn::RebindMask(dpi, first)), dpi, firstLanes);
    hn::Store(k, dpi, kLanes);
    for (int i = 0; i < int(hn::Lanes(dp)); ++i) {
      const int lane = base + i;
      if (firstLanes[i] != 0) sl.depth[lane] = sl.tEntry[lane] + (double(kLanes[i]) + sl.u[lane]) * sl.dt;
    }
    unset = hn::AndNot(first, unset);
  }
};

// Runs lanes(near, base, groupRefill) over the groups of Lanes(DP) lanes (narrower targets take
// the lanes in groups, each until its share of idle lanes), near when the group's byte offsets
// from its first lane fit 32 bits (element offsets times the element size, with a brick's reach
// to spare).
template <class T, class F>
HWY_INLINE void ForLaneGroups(const StreamLanes& sl, int refill, F&& lanes) {
  const int L = int(hn::Lanes(DP()));
  const int groupRefill = std::max(1, std::min(L, (refill * L + kPacketLanes - 1) / kPacketLanes));
  for (int base = 0; base < kPacketLanes; base += L) {
    constexpr int64_t kReach = int64_t(1) << 30;
    bool near = true;
    for (int i = 1; i < L && near; ++i) {
      const int64_t d = sl.addr[base + i] - sl.addr[base];
      near = d > -kReach && d < kReach && d % int64_t(sizeof(T)) == 0;
    }
    if (near) lanes(std::true_type{}, base, groupRefill);
    else lanes(std::false_type{}, base, groupRefill);
  }
}

// Lanes base .. base + Lanes(DP) − 1 of the dvr stream, until `refill` of them are idle.
template <class T, bool kNear>
HWY_INLINE void DvrStreamLanes(StreamLanes& sl, const TableClassifier<DP>& cl, int base, int refill) {
  const DP dp;
  const DPI dpi;
  const int L = int(hn::Lanes(dp));
  auto k = hn::LoadU(dpi, sl.k + base);
  const auto kEnd = hn::LoadU(dpi, sl.kEnd + base);
  auto done = LaneBits(sl.done, base);
  auto live = hn::AndNot(done, hn::Lt(k, kEnd));
  if (int(L - hn::CountTrue(dpi, live)) >= refill) return;
  const LaneSampler<T, kNear> sample(sl, base);
  auto color0 = hn::LoadU(dp, sl.color[0] + base), color1 = hn::LoadU(dp, sl.color[1] + base),
       color2 = hn::LoadU(dp, sl.color[2] + base);
  auto trans = hn::LoadU(dp, sl.transmittance + base);
  const auto onef = hn::Set(dp, 1.0f), ertT = hn::Set(dp, sl.ertT);
  FirstDepths depths(sl, base);
  int64_t taken = 0, steps = 0;
  for (;;) {
    const auto v = sample(k);
    hn::Vec<DP> out[4];
    cl(v, out);
    const auto liveF = hn::RebindMask(dp, live);
    const auto take = sl.checkFinite ? hn::And(liveF, hn::IsFinite(v)) : liveF;
    taken += int64_t(hn::CountTrue(dp, take));
    const auto a = hn::IfThenElseZero(take, out[0]);
    depths.record(sl, base, hn::Gt(a, hn::Zero(dp)), k);
    color0 = hn::Add(color0, hn::Mul(hn::IfThenElseZero(take, out[1]), trans));
    color1 = hn::Add(color1, hn::Mul(hn::IfThenElseZero(take, out[2]), trans));
    color2 = hn::Add(color2, hn::Mul(hn::IfThenElseZero(take, out[3]), trans));
    trans = hn::Mul(trans, hn::Sub(onef, a));
    if (sl.early) done = hn::Or(done, hn::RebindMask(dpi, hn::And(take, hn::Le(trans, ertT))));
    k = hn::Add(k, hn::IfThenElseZero(live, hn::Set(dpi, 1)));
    live = hn::AndNot(done, hn::Lt(k, kEnd));
    ++steps;
    if (int(L - hn::CountTrue(dpi, live)) >= refill) break;
  }
  hn::StoreU(k, dpi, sl.k + base);
  hn::StoreU(color0, dp, sl.color[0] + base);
  hn::StoreU(color1, dp, sl.color[1] + base);
  hn::StoreU(color2, dp, sl.color[2] + base);
  hn::StoreU(trans, dp, sl.transmittance + base);
  sl.done = SetLaneBits(sl.done, base, done);  // done only grows
  sl.taken += taken;
  sl.laneSteps += steps * L;
}

template <class T>
HWY_INLINE void DvrStreamTyped(StreamLanes& sl, const DvrClassifier& c, int refill) {
  const TableClassifier<DP> cl{c.tables()};
  ForLaneGroups<T>(sl, refill, [&](auto near, int base, int groupRefill) {
    DvrStreamLanes<T, decltype(near)::value>(sl, cl, base, groupRefill);
  });
}

// Lanes base .. base + Lanes(DP) − 1 of the extremum stream, until `refill` of them are idle.
// Per sample: a finite value replaces the extremum when it beats it, or equals it at a nearer
// sample.
template <class T, bool kNear>
HWY_INLINE void ExtremumStreamLanes(StreamLanes& sl, int base, int refill) {
  const DP dp;
  const DPI dpi;
  const int L = int(hn::Lanes(dp));
  auto k = hn::LoadU(dpi, sl.k + base);
  const auto kEnd = hn::LoadU(dpi, sl.kEnd + base);
  auto live = hn::Lt(k, kEnd);
  if (int(L - hn::CountTrue(dpi, live)) >= refill) return;
  const LaneSampler<T, kNear> sample(sl, base);
  auto ext = hn::LoadU(dp, sl.extremum + base);
  auto kExt = hn::LoadU(dpi, sl.kExtremum + base);
  auto any = hn::RebindMask(dp, LaneBits(sl.any, base));
  const bool isMax = sl.isMax;
  int64_t taken = 0, steps = 0;
  for (;;) {
    const auto v = sample(k);
    const auto liveF = hn::RebindMask(dp, live);
    const auto take = sl.checkFinite ? hn::And(liveF, hn::IsFinite(v)) : liveF;
    taken += int64_t(hn::CountTrue(dp, take));
    const auto beats = isMax ? hn::Gt(v, ext) : hn::Lt(v, ext);
    const auto nearerTie = hn::And(hn::Eq(v, ext), hn::RebindMask(dp, hn::Lt(k, kExt)));
    const auto upd = hn::And(take, hn::Or(hn::Not(any), hn::Or(beats, nearerTie)));
    ext = hn::IfThenElse(upd, v, ext);
    kExt = hn::IfThenElse(hn::RebindMask(dpi, upd), k, kExt);
    any = hn::Or(any, upd);
    k = hn::Add(k, hn::IfThenElseZero(live, hn::Set(dpi, 1)));
    live = hn::Lt(k, kEnd);
    ++steps;
    if (int(L - hn::CountTrue(dpi, live)) >= refill) break;
  }
  hn::StoreU(k, dpi, sl.k + base);
  hn::StoreU(ext, dp, sl.extremum + base);
  hn::StoreU(kExt, dpi, sl.kExtremum + base);
  sl.any = SetLaneBits(sl.any, base, hn::RebindMask(dpi, any));
  sl.taken += taken;
  sl.laneSteps += steps * L;
}

template <class T>
HWY_INLINE void ExtremumStreamTyped(StreamLanes& sl, int refill) {
  ForLaneGroups<T>(sl, refill, [&](auto near, int base, int groupRefill) {
    ExtremumStreamLanes<T, decltype(near)::value>(sl, base, groupRefill);
  });
}

// Lanes base .. base + Lanes(DP) − 1 of the xray stream, until `refill` of them are idle; μ and
// ∫μ in double, half a vector of lanes at a time.
template <class T, bool kNear>
HWY_INLINE void XrayStreamLanes(StreamLanes& sl, int base, int refill) {
  const DP dp;
  const DPI dpi;
  const hn::Repartition<double, DP> dd;
  const hn::Half<DP> dh;
  const int L = int(hn::Lanes(dp)), LH = int(hn::Lanes(dd));
  auto k = hn::LoadU(dpi, sl.k + base);
  const auto kEnd = hn::LoadU(dpi, sl.kEnd + base);
  auto live = hn::Lt(k, kEnd);
  if (int(L - hn::CountTrue(dpi, live)) >= refill) return;
  const LaneSampler<T, kNear> sample(sl, base);
  hn::Vec<decltype(dd)> optical[2] = {hn::LoadU(dd, sl.optical + base), hn::LoadU(dd, sl.optical + base + LH)};
  const auto mu0 = hn::Set(dd, sl.muScale), off = hn::Set(dd, sl.valueOffset), dt = hn::Set(dd, sl.dt),
             zero = hn::Zero(dd);
  FirstDepths depths(sl, base);
  int64_t taken = 0, steps = 0;
  for (;;) {
    const auto v = sample(k);
    const auto liveF = hn::RebindMask(dp, live);
    const auto take = sl.checkFinite ? hn::And(liveF, hn::IsFinite(v)) : liveF;
    taken += int64_t(hn::CountTrue(dp, take));
    // The lanes with μ > 0 among those taken, and ∫μ += μ·Δt (XrayRun's operations).
    HWY_ALIGN float posF[hn::MaxLanes(dp)];
    // The taken lanes as a mask of double lanes: −1/0 integers, widened (a float mask's bits
    // are a NaN, which compares unordered).
    const hn::Repartition<int64_t, DP> d64;
    const hn::Half<DPI> dih;
    const auto takenI = hn::VecFromMask(dpi, hn::RebindMask(dpi, take));
    for (int h = 0; h < 2; ++h) {
      const auto vh = hn::PromoteTo(dd, h == 0 ? hn::LowerHalf(dh, v) : hn::UpperHalf(dh, v));
      const auto th = hn::PromoteTo(d64, h == 0 ? hn::LowerHalf(dih, takenI) : hn::UpperHalf(dih, takenI));
      const auto mu = hn::Mul(mu0, hn::Sub(vh, off));
      const auto pos = hn::And(hn::Gt(mu, zero), hn::RebindMask(dd, hn::Lt(th, hn::Zero(d64))));
      optical[h] = hn::Add(optical[h], hn::IfThenElseZero(pos, hn::Mul(mu, dt)));
      hn::Store(hn::DemoteTo(dh, hn::VecFromMask(dd, pos)), dh, posF + h * LH);
    }
    depths.record(sl, base, hn::IsNaN(hn::Load(dp, posF)), k);  // a mask's bits (all ones) are a NaN
    k = hn::Add(k, hn::IfThenElseZero(live, hn::Set(dpi, 1)));
    live = hn::Lt(k, kEnd);
    ++steps;
    if (int(L - hn::CountTrue(dpi, live)) >= refill) break;
  }
  hn::StoreU(k, dpi, sl.k + base);
  hn::StoreU(optical[0], dd, sl.optical + base);
  hn::StoreU(optical[1], dd, sl.optical + base + LH);
  sl.taken += taken;
  sl.laneSteps += steps * L;
}

template <class T>
HWY_INLINE void XrayStreamTyped(StreamLanes& sl, int refill) {
  ForLaneGroups<T>(sl, refill, [&](auto near, int base, int groupRefill) {
    XrayStreamLanes<T, decltype(near)::value>(sl, base, groupRefill);
  });
}
#endif

void DvrStream(StreamLanes& sl, const DvrClassifier& c, int refill) {
  ForVoxelType(sl.type, [&](auto t) { DvrStreamTyped<decltype(t)>(sl, c, refill); });
}
void ExtremumStream(StreamLanes& sl, int refill) {
  ForVoxelType(sl.type, [&](auto t) { ExtremumStreamTyped<decltype(t)>(sl, refill); });
}
void XrayStream(StreamLanes& sl, int refill) {
  ForVoxelType(sl.type, [&](auto t) { XrayStreamTyped<decltype(t)>(sl, refill); });
}

}  // namespace HWY_NAMESPACE
}  // namespace brickray::render
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace brickray::render {

HWY_EXPORT(DvrRun);
HWY_EXPORT(DvrStream);
HWY_EXPORT(ExtremumStream);
HWY_EXPORT(XrayStream);
HWY_EXPORT(ExtremumRun);
HWY_EXPORT(XrayRun);

void dvrRun(const SampleRun& run, const DvrClassifier& tf, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(DvrRun)(run, tf, k, kEnd, st);
}
void dvrStream(StreamLanes& lanes, const DvrClassifier& tf, int refill) {
  HWY_DYNAMIC_DISPATCH(DvrStream)(lanes, tf, refill);
}
void extremumStream(StreamLanes& lanes, int refill) { HWY_DYNAMIC_DISPATCH(ExtremumStream)(lanes, refill); }
void xrayStream(StreamLanes& lanes, int refill) { HWY_DYNAMIC_DISPATCH(XrayStream)(lanes, refill); }
void extremumRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(ExtremumRun)(run, k, kEnd, st);
}
void xrayRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(XrayRun)(run, k, kEnd, st);
}

DvrClassifier::DvrClassifier(const TransferFunction& tf, double opacityExponent) {
  // The span of the table: where the opacity can be non-zero. It starts at the zero point
  // before the first non-zero opacity (so a value classifies as non-zero exactly where the
  // function's opacity is: the lerp between a zero node and the next rises from the same
  // point), or at the first point when the opacity starts non-zero; it ends at the zero point
  // after the last non-zero opacity, or, when the opacity stays non-zero, at the last point of
  // either list. Beyond it the table is constant, as the function is where it matters.
  const auto& op = tf.opacityPoints();
  const auto& cp = tf.colorPoints();
  size_t firstNz = 0, lastNz = op.size();
  while (firstNz < op.size() && !(op[firstNz].alpha > 0.0f)) ++firstNz;
  while (lastNz > 0 && !(op[lastNz - 1].alpha > 0.0f)) --lastNz;
  double lo, hi;
  if (firstNz == op.size()) {  // transparent everywhere
    lo = op.front().value;
    hi = op.back().value;
  } else {
    lo = firstNz > 0 ? op[firstNz - 1].value : std::min(op.front().value, cp.front().value);
    hi = lastNz < op.size() ? op[lastNz].value : std::max(op.back().value, cp.back().value);
  }
  // One point (or all at one value): a span of a relative 1e-6 still separates its two sides.
  if (!(hi > lo)) hi = lo + std::max(1e-6 * std::abs(lo), 1e-30);
  const int n = kNodes;
  // Node 0 just below the span's start (the value every value below the span takes: where the
  // span starts at a step up, the value left of it).
  t_.x0 = float(lo);
  if (double(t_.x0) >= lo) t_.x0 = std::nextafter(t_.x0, -std::numeric_limits<float>::infinity());
  t_.scale = float(double(n - 1) / (hi - double(t_.x0)));
  t_.last = float(n - 1);
  for (auto& c : t_.c) c.assign(size_t(n) + 1, 0.0f);
  nonzeroBefore_.assign(size_t(n) + 2, 0);
  for (int i = 0; i < n; ++i) {
    // The node's value: its position inverted in double (node 0 at x0, node n−1 at hi).
    const double v = i == 0 ? double(t_.x0) : i == n - 1 ? hi : double(t_.x0) + double(i) / double(t_.scale);
    const double alpha = tf.opacity(v);
    const Vec3f rgb = tf.color(v);
    double a = alpha;
    if (opacityExponent != 1.0 && alpha > 0.0)
      a = alpha >= 1.0 ? 1.0 : 1.0 - std::pow(1.0 - alpha, opacityExponent);
    a = std::min(std::max(a, 0.0), 1.0);
    t_.c[0][size_t(i)] = float(a);
    // A node of positive opacity keeps it: α' never rounds to zero where α is not.
    if (alpha > 0.0 && !(t_.c[0][size_t(i)] > 0.0f)) t_.c[0][size_t(i)] = std::numeric_limits<float>::denorm_min();
    t_.c[1][size_t(i)] = float(a * double(rgb.x));
    t_.c[2][size_t(i)] = float(a * double(rgb.y));
    t_.c[3][size_t(i)] = float(a * double(rgb.z));
    nonzeroBefore_[size_t(i) + 1] = nonzeroBefore_[size_t(i)] + (alpha > 0.0 ? 1 : 0);
  }
  for (auto& c : t_.c) c[size_t(n)] = c[size_t(n) - 1];
  nonzeroBefore_[size_t(n) + 1] = nonzeroBefore_[size_t(n)];
  for (int c = 0; c < 4; ++c) {
    t_.pairs[c].resize(size_t(n) * 2);
    for (int i = 0; i < n; ++i) {
      t_.pairs[c][size_t(i) * 2] = t_.c[c][size_t(i)];
      t_.pairs[c][size_t(i) * 2 + 1] = t_.c[c][size_t(i) + 1];
    }
  }
}

void DvrClassifier::classifyOne(float v, float out[4]) const {
  const Tables& t = t_;
  const bool nan = std::isnan(v);
  float x = (v - t.x0) * t.scale;
  if (nan) x = 0.0f;
  x = std::min(std::max(x, 0.0f), t.last);
  const int32_t i = int32_t(x);
  const float w = x - float(i);
  for (int c = 0; c < 4; ++c) {
    const float y0 = t.c[c][size_t(i)], y1 = t.c[c][size_t(i) + 1];
    out[c] = nan ? 0.0f : y0 + (y1 - y0) * w;
  }
}

bool DvrClassifier::mayContribute(float lo, float hi) const {
  if (!(lo <= hi)) return false;  // empty (or NaN) range
  const Tables& t = t_;
  // Values at or below node 0 read node 0 alone (their position is clamped to 0 exactly).
  if (hi <= t.x0) return t.c[0][0] > 0.0f;
  // Otherwise the nodes from the lowest value's to one past the highest value's, one more
  // each side for the rounding of a position.
  auto node = [&](float v) {
    const double x = (double(v) - double(t.x0)) * double(t.scale);
    return int64_t(std::floor(std::min(std::max(x, 0.0), double(t.last))));
  };
  const int64_t a = std::max<int64_t>(node(lo) - 1, 0), b = std::min<int64_t>(node(hi) + 2, kNodes - 1);
  return nonzeroBefore_[size_t(b) + 1] - nonzeroBefore_[size_t(a)] > 0;
}

}  // namespace brickray::render
#endif  // HWY_ONCE
