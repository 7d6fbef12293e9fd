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

// A batch is one full vector of floats (8 on AVX2); positions are computed in double (as in
// the scalar code), half a batch per double vector.
using DF = hn::ScalableTag<float>;
using DFI = hn::RebindToSigned<DF>;
using DFU = hn::RebindToUnsigned<DF>;
using D64 = hn::ScalableTag<double>;
using DH = hn::Rebind<float, D64>;     // half a batch of floats (all of it on the scalar target)
using DHI = hn::Rebind<int32_t, D64>;

template <class V>
HWY_INLINE V Lerp(V a, V b, V t) {
  return hn::Add(a, hn::Mul(hn::Sub(b, a), t));  // a + (b − a)·t, rounded twice like lerpf
}

// Two halves into one batch (the scalar target's batch is one lane: no halves).
template <class DFull, class VHalf>
HWY_INLINE hn::Vec<DFull> Join(DFull d, VHalf hi, VHalf lo) {
#if HWY_TARGET == HWY_SCALAR
  (void)d;
  (void)hi;
  return lo;
#else
  return hn::Combine(d, hi, lo);
#endif
}

// The two x-neighbouring voxels (c, c + 1) of a row, as floats, for lanes with voxel offsets
// `off` from the view's voxel 0.
template <class T, class D>
HWY_INLINE void RowPair(D df, const uint8_t* base, hn::Vec<hn::RebindToSigned<D>> off, hn::Vec<D>& v0, hn::Vec<D>& v1) {
  const hn::RebindToSigned<D> di;
  const hn::RebindToUnsigned<D> du;
  const auto* b32 = reinterpret_cast<const int32_t*>(base);
  if constexpr (sizeof(T) == 4) {  // float: two 32-bit loads
    const auto bytes = hn::ShiftLeft<2>(off);
    v0 = hn::BitCast(df, hn::GatherOffset(di, b32, bytes));
    v1 = hn::BitCast(df, hn::GatherOffset(di, b32, hn::Add(bytes, hn::Set(di, 4))));
  } else if constexpr (sizeof(T) == 2) {  // one 32-bit load holds both
    const auto w = hn::GatherOffset(di, b32, hn::ShiftLeft<1>(off));
    if constexpr (std::is_signed<T>::value) {
      v0 = hn::ConvertTo(df, hn::ShiftRight<16>(hn::ShiftLeft<16>(w)));
      v1 = hn::ConvertTo(df, hn::ShiftRight<16>(w));
    } else {
      const auto u = hn::BitCast(du, w);
      v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(u, hn::Set(du, 0xFFFFu))));
      v1 = hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<16>(u)));
    }
  } else {  // uint8: one 32-bit load (two bytes past the pair: the brick's read slack)
    const auto u = hn::BitCast(du, hn::GatherOffset(di, b32, off));
    v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(u, hn::Set(du, 0xFFu))));
    v1 = hn::ConvertTo(df, hn::BitCast(di, hn::And(hn::ShiftRight<8>(u), hn::Set(du, 0xFFu))));
  }
}

// The trilinear interpolant of the cells at element offsets `off` from base (strides per lane),
// at local coordinates f.
template <class T, class D>
HWY_INLINE hn::Vec<D> InterpolateAt(D df, const uint8_t* base, hn::Vec<hn::RebindToSigned<D>> off,
                                     hn::Vec<hn::RebindToSigned<D>> sy, hn::Vec<hn::RebindToSigned<D>> sz,
                                     hn::Vec<D> f[3]) {
  hn::Vec<D> v0, v1, v2, v3, v4, v5, v6, v7;
  RowPair<T>(df, base, off, v0, v1);
  RowPair<T>(df, base, hn::Add(off, sy), v2, v3);
  RowPair<T>(df, base, hn::Add(off, sz), v4, v5);
  RowPair<T>(df, base, hn::Add(off, hn::Add(sy, sz)), v6, v7);
  const auto x00 = Lerp(v0, v1, f[0]), x10 = Lerp(v2, v3, f[0]);
  const auto x01 = Lerp(v4, v5, f[0]), x11 = Lerp(v6, v7, f[0]);
  return Lerp(Lerp(x00, x10, f[1]), Lerp(x01, x11, f[1]), f[2]);
}

// The same from cell coordinates relative to the view's voxel 0, one view for all lanes.
template <class T, class D>
HWY_INLINE hn::Vec<D> Interpolate(D df, const uint8_t* voxels, int32_t strideY, int32_t strideZ,
                                   hn::Vec<hn::RebindToSigned<D>> c[3], hn::Vec<D> f[3]) {
  const hn::RebindToSigned<D> di;
  const auto sy = hn::Set(di, strideY), sz = hn::Set(di, strideZ);
  const auto off = hn::Add(c[0], hn::Add(hn::Mul(c[1], sy), hn::Mul(c[2], sz)));
  return InterpolateAt<T>(df, voxels, off, sy, sz, f);
}

// The interpolant at the batch of samples k, k+1, ... (one full vector; lanes past the run's end
// sample on, clamped to the leaf: inside the brick).
template <class T>
HWY_INLINE hn::Vec<DF> SampleBatch(const SampleRun& r, int64_t k) {
  const DF df;
  const DFI di;
  const D64 dd;
  const DH dh;
  const DHI dhi;
  const size_t NH = hn::Lanes(dd);
  const auto u = hn::Set(dd, r.u), dt = hn::Set(dd, r.dt);
  const auto zero = hn::Zero(dd), one = hn::Set(dd, 1.0);
  hn::Vec<DH> fh[2][3];
  hn::Vec<DHI> ch[2][3];
  const int halves = int(hn::Lanes(df) / NH);
  for (int h = 0; h < halves; ++h) {
    // s = (k + u)·dt, p = o + d·s.
    const auto s = hn::Mul(hn::Add(hn::Add(hn::Set(dd, double(k + int64_t(size_t(h) * NH))), hn::Iota(dd, 0.0)), u), dt);
    for (int a = 0; a < 3; ++a) {
      const auto p = hn::Add(hn::Set(dd, r.o[a]), hn::Mul(hn::Set(dd, r.d[a]), s));
      // The cell of the leaf holding p (floor, clamped), and p's local coordinate in it.
      const auto cell =
          hn::Min(hn::Max(hn::Floor(p), hn::Set(dd, double(r.lo[a]))), hn::Set(dd, double(r.hi[a] - 1)));
      fh[h][a] = hn::DemoteTo(dh, hn::Min(hn::Max(hn::Sub(p, cell), zero), one));
      ch[h][a] = hn::Sub(hn::DemoteTo(dhi, cell), hn::Set(dhi, r.first[a]));
    }
  }
  hn::Vec<DF> f[3];
  hn::Vec<DFI> c[3];
  for (int a = 0; a < 3; ++a) {
    f[a] = Join(df, fh[halves - 1][a], fh[0][a]);
    c[a] = Join(di, ch[halves - 1][a], ch[0][a]);
  }
  return Interpolate<T>(df, r.voxels, r.strideY, r.strideZ, c, f);
}

// Table lookups for the classifier: small tables (the usual transfer function, up to 32
// merged segments) sit in registers and are read by lane permutes; larger ones are gathered.
// Both fetch the same floats.
constexpr size_t kRegEntries = 32;

template <class D>
struct GatherTable {
  static constexpr bool kRegisters = false;
  const float* data;
  HWY_INLINE hn::Vec<D> operator()(hn::Vec<hn::RebindToSigned<D>> idx) const { return hn::GatherIndex(D(), data, idx); }
};

template <class D, int P>
struct RegTable {  // P parts of Lanes(D) floats: up to kRegEntries
  static constexpr bool kRegisters = true;
  hn::Vec<D> part[P];
  RegTable(const float* data, size_t) {  // data: kRegEntries floats
    const D d;
    for (int p = 0; p < P; ++p) part[p] = hn::LoadU(d, data + size_t(p) * hn::Lanes(d));
  }
  HWY_INLINE hn::Vec<D> operator()(hn::Vec<hn::RebindToSigned<D>> idx) const {
    const D d;
    const hn::RebindToSigned<D> di;
    const int L = int(hn::Lanes(d));
    const auto lo = hn::IndicesFromVec(d, hn::And(idx, hn::Set(di, int32_t(L - 1))));
    auto r = hn::TableLookupLanes(part[0], lo);
    for (int p = 1; p < P; ++p)
      r = hn::IfThenElse(hn::RebindMask(d, hn::Gt(idx, hn::Set(di, int32_t(p * L - 1)))), hn::TableLookupLanes(part[p], lo), r);
    return r;
  }
};

// Opacity and colour of a batch of values (DvrClassifier::classifyOne per lane).
template <class D, class Table>
struct Classifier {
  const DvrClassifier::Tables& t;
  Table x, invW, y[4], dy[4];

  template <class Make>
  Classifier(const DvrClassifier::Tables& tables, Make&& make)
      : t(tables),
        x(make(tables.x, tables.regX, tables.x.size())),
        invW(make(tables.invWidth, tables.regInvWidth, tables.invWidth.size())),
        y{make(tables.y[0], tables.regY[0], tables.y[0].size()), make(tables.y[1], tables.regY[1], tables.y[1].size()),
          make(tables.y[2], tables.regY[2], tables.y[2].size()), make(tables.y[3], tables.regY[3], tables.y[3].size())},
        dy{make(tables.dy[0], tables.regDy[0], tables.dy[0].size()),
           make(tables.dy[1], tables.regDy[1], tables.dy[1].size()),
           make(tables.dy[2], tables.regDy[2], tables.dy[2].size()),
           make(tables.dy[3], tables.regDy[3], tables.dy[3].size())} {}

  HWY_INLINE void operator()(hn::Vec<D> v, hn::Vec<D> out[4]) const {
    const D df;
    const hn::RebindToSigned<D> di;
    const auto below = hn::Not(hn::Gt(v, hn::Set(df, t.x0)));  // NaN too
    const auto above = hn::Not(hn::Lt(v, hn::Set(df, t.xn)));
    const auto inside = hn::Not(hn::Or(below, above));
    // The segment: the last whose start is at or below v. Small tables count the inner starts at
    // or below v (no memory access); large ones start from the bin and go forward.
    const auto vc = hn::IfThenElse(inside, v, hn::Set(df, t.x0));
    hn::Vec<hn::RebindToSigned<D>> seg;
    if constexpr (Table::kRegisters) {
      seg = hn::Zero(di);
      const size_t segs = t.x.size() - 1;
      for (size_t j = 1; j < segs; ++j)
        seg = hn::Sub(seg, hn::VecFromMask(di, hn::RebindMask(di, hn::Le(hn::Set(df, t.x[j]), vc))));
    } else {
      const auto bin = hn::Min(hn::ConvertTo(di, hn::Mul(hn::Sub(vc, hn::Set(df, t.x0)), hn::Set(df, t.scale))),
                               hn::Set(di, int32_t(t.binSegment.size()) - 1));
      seg = hn::GatherIndex(di, t.binSegment.data(), bin);
      const auto insideI = hn::RebindMask(di, inside);
      for (;;) {
        const auto step = hn::And(insideI, hn::RebindMask(di, hn::Le(x(hn::Add(seg, hn::Set(di, 1))), vc)));
        if (hn::AllFalse(di, step)) break;
        seg = hn::Add(seg, hn::IfThenElseZero(step, hn::Set(di, 1)));
      }
    }
    const auto w = hn::Mul(hn::Sub(vc, x(seg)), invW(seg));
    const auto one = hn::Set(df, 1.0f);
    for (int ch = 0; ch < 4; ++ch) {
      auto val = hn::Add(y[ch](seg), hn::Mul(dy[ch](seg), w));
      val = hn::IfThenElse(below, hn::Set(df, t.first[ch]), hn::IfThenElse(above, hn::Set(df, t.last[ch]), val));
      if (ch == 0) {
        // Opacity correction 1 − (1 − α)^e for e = 1/2, 1/4; NaN values contribute nothing.
        if (t.exponent == 1) val = hn::Sub(one, hn::Sqrt(hn::Sub(one, val)));
        if (t.exponent == 2) val = hn::Sub(one, hn::Sqrt(hn::Sqrt(hn::Sub(one, val))));
        if (t.exponent >= 3) {  // e = 2, 4: (1 − α) squared once or twice
          auto tr = hn::Sub(one, val);
          tr = hn::Mul(tr, tr);
          if (t.exponent == 4) tr = hn::Mul(tr, tr);
          val = hn::Sub(one, tr);
        }
        val = hn::IfThenZeroElse(hn::IsNaN(v), val);
      }
      out[ch] = val;
    }
  }
};

// Calls f(classifier) with the classifier for lanes of D: tables in registers (up to four
// vectors each) when they fit, else gathered.
template <class D, int P, class F>
HWY_INLINE void WithRegClassifier(const DvrClassifier::Tables& t, F&& f) {
  const Classifier<D, RegTable<D, P>> cl(t, [](const std::vector<float>&, const std::vector<float>& reg, size_t n) {
    return RegTable<D, P>(reg.data(), n);
  });
  f(cl);
}

template <class D, class F>
HWY_INLINE void WithClassifier(const DvrClassifier& c, F&& f) {
  const DvrClassifier::Tables& t = c.tables();
  const size_t L = hn::Lanes(D());
  const size_t parts = (t.x.size() + L - 1) / L;
  if (t.x.size() <= kRegEntries) {
    switch (parts) {
      case 1: WithRegClassifier<D, 1>(t, f); return;
      case 2: WithRegClassifier<D, 2>(t, f); return;
      case 3: WithRegClassifier<D, 3>(t, f); return;
      case 4: WithRegClassifier<D, 4>(t, f); return;
      default: break;
    }
  }
  const Classifier<D, GatherTable<D>> cl(
      t, [](const std::vector<float>& full, const std::vector<float>&, size_t) { return GatherTable<D>{full.data()}; });
  f(cl);
}

template <class T, class Classify>
HWY_INLINE void DvrSamples(const SampleRun& r, const Classify& classify, int64_t k, int64_t kEnd, RunState& st) {
  const DF df;
  const size_t B = hn::Lanes(df);
  HWY_ALIGN float v[hn::MaxLanes(df)], ch[4][hn::MaxLanes(df)];
  const double tEntry = st.tEntry, dt = r.dt;
  Vec3f color = st.color;
  float trans = st.transmittance;
  for (int64_t kb = k; kb < kEnd; kb += int64_t(B)) {
    const auto vv = SampleBatch<T>(r, kb);
    hn::Vec<DF> out[4];
    classify(vv, out);
    hn::Store(vv, df, v);
    for (int c = 0; c < 4; ++c) hn::Store(out[c], df, ch[c]);
    const int n = int(std::min<int64_t>(int64_t(B), kEnd - kb));
    // In order, without branches on the data: a sample of zero opacity composites exactly
    // nothing (C + c·(T·0) = C, T·(1 − 0) = T), so it needs no test.
    for (int i = 0; i < n; ++i) {
      const bool finite = !st.checkFinite || std::isfinite(v[i]);
      st.taken += finite;
      float a = finite ? ch[0][i] : 0.0f;
      if (st.opacityExp != 0.0f && a > 0.0f) a = 1.0f - std::exp2(st.opacityExp * std::log2(1.0f - a));
      if (st.depth == std::numeric_limits<double>::infinity() && a > 0.0f)
        st.depth = tEntry + (double(kb + i) + r.u) * dt;
      color += Vec3f{ch[1][i], ch[2][i], ch[3][i]} * (trans * a);
      trans *= 1.0f - a;
      if (st.early && trans <= st.ertT) {
        st.done = true;
        st.color = color;
        st.transmittance = trans;
        return;
      }
    }
  }
  st.color = color;
  st.transmittance = trans;
}

template <class T>
HWY_INLINE void DvrRunTyped(const SampleRun& r, const DvrClassifier& c, int64_t k, int64_t kEnd, RunState& st) {
  WithClassifier<DF>(c, [&](const auto& cl) { DvrSamples<T>(r, cl, k, kEnd, st); });
}

void DvrRun(const SampleRun& r, const DvrClassifier& c, int64_t k, int64_t kEnd, RunState& st) {
  switch (r.type) {
    case BrickType::kUInt8: DvrRunTyped<uint8_t>(r, c, k, kEnd, st); break;
    case BrickType::kUInt16: DvrRunTyped<uint16_t>(r, c, k, kEnd, st); break;
    case BrickType::kInt16: DvrRunTyped<int16_t>(r, c, k, kEnd, st); break;
    case BrickType::kFloat32: DvrRunTyped<float>(r, c, k, kEnd, st); break;
  }
}

// ------------------------------------------------------------------------------------------
// Streams: lanes are rays.

template <class T>
HWY_INLINE void DvrStreamScalar(StreamLanes& sl, const DvrClassifier& c) {
  // One lane at a time, through the single-ray kernel: the same operations per sample. Every
  // live lane runs to the end of its run, so all lanes come back idle.
  for (int i = 0; i < kPacketLanes; ++i) {
    if (sl.k[i] >= sl.kEnd[i] || (sl.done >> i & 1)) continue;
    SampleRun r;
    r.voxels = sl.base + int64_t(sl.org[i]) * int64_t(sizeof(T));
    r.type = sl.type;
    r.strideY = sl.strideY[i];
    r.strideZ = sl.strideZ[i];
    for (int a = 0; a < 3; ++a) {
      r.first[a] = sl.first[a][i];
      r.lo[a] = int32_t(sl.lo[a][i]);
      r.hi[a] = int32_t(sl.hiM1[a][i]) + 1;
      r.o[a] = sl.o[a][i];
      r.d[a] = sl.d[a][i];
    }
    r.u = sl.u[i];
    r.dt = sl.dt;
    RunState st;
    st.tEntry = sl.tEntry[i];
    st.checkFinite = sl.checkFinite;
    st.early = sl.early;
    st.ertT = sl.ertT;
    st.opacityExp = sl.opacityExp;
    st.color = {sl.color[0][i], sl.color[1][i], sl.color[2][i]};
    st.transmittance = sl.transmittance[i];
    st.depth = sl.depth[i];
    WithClassifier<DF>(c, [&](const auto& cl) { DvrSamples<T>(r, cl, sl.k[i], sl.kEnd[i], st); });
    sl.color[0][i] = st.color.x;
    sl.color[1][i] = st.color.y;
    sl.color[2][i] = st.color.z;
    sl.transmittance[i] = st.transmittance;
    sl.depth[i] = st.depth;
    sl.taken += st.taken;
    sl.k[i] = sl.kEnd[i];
    if (st.done) sl.done |= 1u << i;
  }
}

#if HWY_TARGET != HWY_SCALAR
using DP = hn::CappedTag<float, kPacketLanes>;
using DPI = hn::RebindToSigned<DP>;
using DPH = hn::Half<DP>;
using DPD = hn::Rebind<double, DPH>;
using DPHI = hn::Rebind<int32_t, DPH>;

// Lanes base .. base + Lanes(DP) − 1, until `refill` of them are idle.
template <class T, class Classify>
HWY_INLINE void DvrStreamLanes(StreamLanes& sl, const Classify& cl, int base, int refill) {
  const DP dp;
  const DPI dpi;
  const DPH dh;
  const DPD dd;
  const DPHI dhi;
  const int L = int(hn::Lanes(dp)), LH = int(hn::Lanes(dd));
  const int halves = L / LH;
  auto k = hn::LoadU(dpi, sl.k + base);
  const auto kEnd = hn::LoadU(dpi, sl.kEnd + base);
  HWY_ALIGN int32_t doneLanes[hn::MaxLanes(dp)];
  for (int i = 0; i < L; ++i) doneLanes[i] = (sl.done >> (base + i) & 1) ? -1 : 0;
  auto done = hn::Lt(hn::Load(dpi, doneLanes), hn::Zero(dpi));
  auto live = hn::AndNot(done, hn::Lt(k, kEnd));
  if (int(L - hn::CountTrue(dpi, live)) >= refill) return;
  // What idle lanes read: the first cell of a live lane's view.
  const int anyLive = int(hn::FindFirstTrue(dpi, live));
  const auto orgIdle = hn::Set(dpi, sl.org[base + anyLive]);
  const auto syIdle = hn::Set(dpi, sl.strideY[base + anyLive]), szIdle = hn::Set(dpi, sl.strideZ[base + anyLive]);
  const auto org = hn::LoadU(dpi, sl.org + base), sy = hn::LoadU(dpi, sl.strideY + base),
             sz = hn::LoadU(dpi, sl.strideZ + base);
  hn::Vec<DPI> first[3];
  for (int a = 0; a < 3; ++a) first[a] = hn::LoadU(dpi, sl.first[a] + base);
  hn::Vec<DPD> o[2][3], d[2][3], uu[2], lo[2][3], hiM1[2][3];
  for (int h = 0; h < halves; ++h) {
    const int at = base + h * LH;
    for (int a = 0; a < 3; ++a) {
      o[h][a] = hn::LoadU(dd, sl.o[a] + at);
      d[h][a] = hn::LoadU(dd, sl.d[a] + at);
      lo[h][a] = hn::LoadU(dd, sl.lo[a] + at);
      hiM1[h][a] = hn::LoadU(dd, sl.hiM1[a] + at);
    }
    uu[h] = hn::LoadU(dd, sl.u + at);
  }
  auto color0 = hn::LoadU(dp, sl.color[0] + base), color1 = hn::LoadU(dp, sl.color[1] + base),
       color2 = hn::LoadU(dp, sl.color[2] + base);
  auto trans = hn::LoadU(dp, sl.transmittance + base);
  const auto dt = hn::Set(dd, sl.dt), zero = hn::Zero(dd), one = hn::Set(dd, 1.0);
  const auto onef = hn::Set(dp, 1.0f), ertT = hn::Set(dp, sl.ertT);
  HWY_ALIGN float lanesF[hn::MaxLanes(dp)];
  HWY_ALIGN int32_t kLanes[hn::MaxLanes(dp)];
  for (int i = 0; i < L; ++i)
    lanesF[i] = sl.depth[base + i] == std::numeric_limits<double>::infinity() ? 1.0f : 0.0f;
  auto depthUnset = hn::Gt(hn::Load(dp, lanesF), hn::Zero(dp));
  int64_t taken = 0;
  for (;;) {
    // s = (k + u)·dt per lane, p = o + d·s.
    hn::Vec<DPH> fh[2][3];
    hn::Vec<DPHI> ch[2][3];
    for (int h = 0; h < halves; ++h) {
      const auto kh = hn::PromoteTo(dd, h == 0 ? hn::LowerHalf(dhi, k) : hn::UpperHalf(dhi, k));
      const auto s = hn::Mul(hn::Add(kh, uu[h]), dt);
      for (int a = 0; a < 3; ++a) {
        const auto p = hn::Add(o[h][a], hn::Mul(d[h][a], s));
        const auto cell = hn::Min(hn::Max(hn::Floor(p), lo[h][a]), hiM1[h][a]);
        fh[h][a] = hn::DemoteTo(dh, hn::Min(hn::Max(hn::Sub(p, cell), zero), one));
        ch[h][a] = hn::DemoteTo(dhi, cell);
      }
    }
    hn::Vec<DP> f[3];
    hn::Vec<DPI> c[3];
    for (int a = 0; a < 3; ++a) {
      f[a] = Join(dp, fh[halves - 1][a], fh[0][a]);
      c[a] = hn::IfThenElseZero(live, hn::Sub(Join(dpi, ch[halves - 1][a], ch[0][a]), first[a]));
    }
    // The cell's offset in elements from base; idle lanes read a live lane's first cell.
    const auto syL = hn::IfThenElse(live, sy, syIdle), szL = hn::IfThenElse(live, sz, szIdle);
    const auto off = hn::Add(hn::IfThenElse(live, org, orgIdle), hn::Add(c[0], hn::Add(hn::Mul(c[1], syL), hn::Mul(c[2], szL))));
    const auto v = InterpolateAt<T>(dp, sl.base, off, syL, szL, f);
    hn::Vec<DP> out[4];
    cl(v, out);
    const auto liveF = hn::RebindMask(dp, live);
    const auto take = sl.checkFinite ? hn::And(liveF, hn::IsFinite(v)) : liveF;
    taken += int64_t(hn::CountTrue(dp, take));
    auto a = hn::IfThenElseZero(take, out[0]);
    if (sl.opacityExp != 0.0f) {  // a raw α: corrected per lane, as in the single-ray kernel
      hn::Store(a, dp, lanesF);
      for (int i = 0; i < L; ++i)
        if (lanesF[i] > 0.0f) lanesF[i] = 1.0f - std::exp2(sl.opacityExp * std::log2(1.0f - lanesF[i]));
      a = hn::Load(dp, lanesF);
    }
    // The depth of a lane's first contribution (once per ray: the test is a mask).
    const auto firstHit = hn::And(depthUnset, hn::Gt(a, hn::Zero(dp)));
    if (!hn::AllFalse(dp, firstHit)) {
      hn::Store(hn::VecFromMask(dp, firstHit), dp, lanesF);
      hn::Store(k, dpi, kLanes);
      for (int i = 0; i < L; ++i) {
        const int lane = base + i;
        if (lanesF[i] != 0.0f) sl.depth[lane] = sl.tEntry[lane] + (double(kLanes[i]) + sl.u[lane]) * sl.dt;
      }
      depthUnset = hn::AndNot(firstHit, depthUnset);
    }
    const auto ta = hn::Mul(trans, a);
    color0 = hn::Add(color0, hn::Mul(out[1], ta));
    color1 = hn::Add(color1, hn::Mul(out[2], ta));
    color2 = hn::Add(color2, hn::Mul(out[3], ta));
    trans = hn::Mul(trans, hn::Sub(onef, a));
    if (sl.early) done = hn::Or(done, hn::RebindMask(dpi, hn::And(take, hn::Le(trans, ertT))));
    k = hn::Add(k, hn::IfThenElseZero(live, hn::Set(dpi, 1)));
    live = hn::AndNot(done, hn::Lt(k, kEnd));
    if (int(L - hn::CountTrue(dpi, live)) >= refill) break;
  }
  hn::StoreU(k, dpi, sl.k + base);
  hn::StoreU(color0, dp, sl.color[0] + base);
  hn::StoreU(color1, dp, sl.color[1] + base);
  hn::StoreU(color2, dp, sl.color[2] + base);
  hn::StoreU(trans, dp, sl.transmittance + base);
  hn::Store(hn::VecFromMask(dpi, done), dpi, doneLanes);
  for (int i = 0; i < L; ++i)
    if (doneLanes[i]) sl.done |= 1u << (base + i);
  sl.taken += taken;
}

template <class T>
HWY_INLINE void DvrStreamTyped(StreamLanes& sl, const DvrClassifier& c, int refill) {
  WithClassifier<DP>(c, [&](const auto& cl) {
    const int L = int(hn::Lanes(DP()));
    // Narrower targets take the lanes in groups, each until its share of idle lanes.
    const int groupRefill = std::max(1, std::min(L, (refill * L + kPacketLanes - 1) / kPacketLanes));
    for (int base = 0; base < kPacketLanes; base += L) DvrStreamLanes<T>(sl, cl, base, groupRefill);
  });
}
#else
template <class T>
HWY_INLINE void DvrStreamTyped(StreamLanes& sl, const DvrClassifier& c, int) {
  DvrStreamScalar<T>(sl, c);
}
#endif

void DvrStream(StreamLanes& sl, const DvrClassifier& c, int refill) {
  switch (sl.type) {
    case BrickType::kUInt8: DvrStreamTyped<uint8_t>(sl, c, refill); break;
    case BrickType::kUInt16: DvrStreamTyped<uint16_t>(sl, c, refill); break;
    case BrickType::kInt16: DvrStreamTyped<int16_t>(sl, c, refill); break;
    case BrickType::kFloat32: DvrStreamTyped<float>(sl, c, refill); break;
  }
}

template <class T>
HWY_INLINE void ExtremumTyped(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  const DF df;
  const size_t B = hn::Lanes(df);
  HWY_ALIGN float v[hn::MaxLanes(df)];
  for (int64_t kb = k; kb < kEnd; kb += int64_t(B)) {
    const auto vv = SampleBatch<T>(r, kb);
    const int n = int(std::min<int64_t>(int64_t(B), kEnd - kb));
    // Nothing in this batch can beat the extremum or tie it: pass it (ties are rare but need
    // their depth test).
    if (st.any && !st.checkFinite) {
      const auto e = hn::Set(df, st.extremum);
      const auto beat = st.isMax ? hn::Ge(vv, e) : hn::Le(vv, e);
      const auto valid = hn::FirstN(df, size_t(n));
      if (hn::AllFalse(df, hn::And(beat, valid))) {
        st.taken += n;
        continue;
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
  }
}

void ExtremumRun(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  switch (r.type) {
    case BrickType::kUInt8: ExtremumTyped<uint8_t>(r, k, kEnd, st); break;
    case BrickType::kUInt16: ExtremumTyped<uint16_t>(r, k, kEnd, st); break;
    case BrickType::kInt16: ExtremumTyped<int16_t>(r, k, kEnd, st); break;
    case BrickType::kFloat32: ExtremumTyped<float>(r, k, kEnd, st); break;
  }
}

template <class T>
HWY_INLINE void XrayTyped(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  const DF df;
  const size_t B = hn::Lanes(df);
  HWY_ALIGN float v[hn::MaxLanes(df)];
  for (int64_t kb = k; kb < kEnd; kb += int64_t(B)) {
    hn::Store(SampleBatch<T>(r, kb), df, v);
    const int n = int(std::min<int64_t>(int64_t(B), kEnd - kb));
    for (int i = 0; i < n; ++i) {
      if (st.checkFinite && !std::isfinite(v[i])) continue;
      ++st.taken;
      const double mu = st.muScale * (double(v[i]) - st.valueOffset);
      if (mu > 0.0) {
        if (st.depth == std::numeric_limits<double>::infinity()) st.depth = st.tEntry + (double(kb + i) + r.u) * r.dt;
        st.optical += mu * r.dt;
      }
    }
  }
}

void XrayRun(const SampleRun& r, int64_t k, int64_t kEnd, RunState& st) {
  switch (r.type) {
    case BrickType::kUInt8: XrayTyped<uint8_t>(r, k, kEnd, st); break;
    case BrickType::kUInt16: XrayTyped<uint16_t>(r, k, kEnd, st); break;
    case BrickType::kInt16: XrayTyped<int16_t>(r, k, kEnd, st); break;
    case BrickType::kFloat32: XrayTyped<float>(r, k, kEnd, st); break;
  }
}

}  // namespace HWY_NAMESPACE
}  // namespace brickray::render
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace brickray::render {

HWY_EXPORT(DvrRun);
HWY_EXPORT(DvrStream);
HWY_EXPORT(ExtremumRun);
HWY_EXPORT(XrayRun);

void dvrRun(const SampleRun& run, const DvrClassifier& tf, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(DvrRun)(run, tf, k, kEnd, st);
}
void dvrStream(StreamLanes& lanes, const DvrClassifier& tf, int refill) {
  HWY_DYNAMIC_DISPATCH(DvrStream)(lanes, tf, refill);
}
void extremumRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(ExtremumRun)(run, k, kEnd, st);
}
void xrayRun(const SampleRun& run, int64_t k, int64_t kEnd, RunState& st) {
  HWY_DYNAMIC_DISPATCH(XrayRun)(run, k, kEnd, st);
}

namespace {

// A piecewise-linear function over points (x, y), constant beyond the ends, with steps at
// equal x (transfer_function.cpp's convention): the value just right of x, and the limit from
// the left at x.
struct Pwl {
  std::vector<double> x;
  std::vector<double> y;
  double right(double v) const {
    if (!(v > x.front())) return y.front();
    if (!(v < x.back())) return y.back();
    const size_t i = size_t(std::upper_bound(x.begin(), x.end(), v) - x.begin());  // first x > v
    const double w = x[i] > x[i - 1] ? (v - x[i - 1]) / (x[i] - x[i - 1]) : 1.0;
    return y[i - 1] + (y[i] - y[i - 1]) * w;
  }
  double left(double v) const {
    if (!(v > x.front())) return y.front();
    if (v > x.back()) return y.back();
    const size_t i = size_t(std::lower_bound(x.begin(), x.end(), v) - x.begin());  // first x >= v
    const double w = x[i] > x[i - 1] ? (v - x[i - 1]) / (x[i] - x[i - 1]) : 1.0;
    return y[i - 1] + (y[i] - y[i - 1]) * w;
  }
};

}  // namespace

DvrClassifier::DvrClassifier(const TransferFunction& tf, float opacityExponent) {
  Pwl ch[4];
  for (const auto& p : tf.opacityPoints()) {
    ch[0].x.push_back(p.value);
    ch[0].y.push_back(p.alpha);
  }
  for (const auto& p : tf.colorPoints())
    for (int c = 1; c < 4; ++c) {
      ch[c].x.push_back(p.value);
      ch[c].y.push_back(c == 1 ? p.rgb.x : c == 2 ? p.rgb.y : p.rgb.z);
    }
  std::vector<double> xs = ch[0].x;
  xs.insert(xs.end(), ch[1].x.begin(), ch[1].x.end());
  std::sort(xs.begin(), xs.end());
  // Merged segments of non-zero width in float (points closer than a float ulp merge).
  std::vector<float> fx;
  for (double x : xs)
    if (fx.empty() || float(x) > fx.back()) fx.push_back(float(x));
  t_.exponent = opacityExponent == 0.5f    ? 1
                : opacityExponent == 0.25f ? 2
                : opacityExponent == 2.0f  ? 3
                : opacityExponent == 4.0f  ? 4
                                           : 0;
  raw_ = opacityExponent != 1.0f && t_.exponent == 0;
  for (int c = 0; c < 4; ++c) {
    t_.first[c] = float(ch[c].y.front());
    t_.last[c] = float(ch[c].y.back());
  }
  t_.x0 = fx.front();
  t_.xn = fx.back();
  t_.x = fx;
  if (fx.size() == 1) t_.x.push_back(fx.back());  // one point: no segment is ever used
  const size_t segs = t_.x.size() - 1;
  t_.invWidth.assign(segs, 0.0f);
  for (int c = 0; c < 4; ++c) {
    t_.y[c].assign(segs, 0.0f);
    t_.dy[c].assign(segs, 0.0f);
  }
  for (size_t j = 0; j < segs; ++j) {
    if (t_.x[j + 1] > t_.x[j]) t_.invWidth[j] = 1.0f / (t_.x[j + 1] - t_.x[j]);
    for (int c = 0; c < 4; ++c) {
      const float y0 = float(ch[c].right(t_.x[j])), y1 = float(ch[c].left(t_.x[j + 1]));
      t_.y[c][j] = y0;
      t_.dy[c][j] = y1 - y0;
    }
  }
  // Register copies, padded to 32 entries (used when every segment fits).
  auto pad = [](const std::vector<float>& v) {
    std::vector<float> out(32, 0.0f);
    std::copy(v.begin(), v.begin() + long(std::min<size_t>(v.size(), 32)), out.begin());
    return out;
  };
  t_.regX = pad(t_.x);
  t_.regInvWidth = pad(t_.invWidth);
  for (int c = 0; c < 4; ++c) {
    t_.regY[c] = pad(t_.y[c]);
    t_.regDy[c] = pad(t_.dy[c]);
  }
  constexpr int kBins = 1024;
  t_.scale = t_.xn > t_.x0 ? float(kBins) / (t_.xn - t_.x0) : 0.0f;
  t_.binSegment.assign(kBins, 0);
  size_t j = 0;
  for (int bin = 0; bin < kBins; ++bin) {
    // One bin of margin: rounding of (v − x0)·scale may put v one bin high.
    const float start = t_.x0 + float(bin - 1) / (t_.scale > 0 ? t_.scale : 1.0f);
    while (j + 1 < segs && t_.x[j + 1] <= start) ++j;
    t_.binSegment[size_t(bin)] = int32_t(j);
  }
}

void DvrClassifier::classifyOne(float v, float& a, Vec3f& rgb) const {
  const Tables& t = t_;
  float out[4];
  if (!(v > t.x0) || !(v < t.xn)) {
    for (int c = 0; c < 4; ++c) out[c] = !(v > t.x0) ? t.first[c] : t.last[c];
  } else {
    const int32_t bin = std::min(int32_t((v - t.x0) * t.scale), int32_t(t.binSegment.size()) - 1);
    size_t seg = size_t(t.binSegment[size_t(bin)]);
    while (t.x[seg + 1] <= v) ++seg;
    const float w = (v - t.x[seg]) * t.invWidth[seg];
    for (int c = 0; c < 4; ++c) out[c] = t.y[c][seg] + t.dy[c][seg] * w;
  }
  float alpha = out[0];
  if (t.exponent == 1) alpha = 1.0f - std::sqrt(1.0f - alpha);
  if (t.exponent == 2) alpha = 1.0f - std::sqrt(std::sqrt(1.0f - alpha));
  if (t.exponent >= 3) {
    float tr = 1.0f - alpha;
    tr = tr * tr;
    if (t.exponent == 4) tr = tr * tr;
    alpha = 1.0f - tr;
  }
  a = std::isnan(v) ? 0.0f : alpha;
  rgb = {out[1], out[2], out[3]};
}

}  // namespace brickray::render
#endif  // HWY_ONCE
