#include "worker/render/iso_intersect.h"

#include <algorithm>
#include <cmath>

namespace brickray::render {

namespace {

double evalCubicD(double a, double b, double c, double d, double x) { return ((a * x + b) * x + c) * x + d; }

double polish(double a, double b, double c, double d, double x) {
  for (int i = 0; i < 4; ++i) {
    const double f = evalCubicD(a, b, c, d, x);
    const double df = (3.0 * a * x + 2.0 * b) * x + c;
    if (f == 0.0 || df == 0.0 || !std::isfinite(df)) break;
    const double nx = x - f / df;
    if (!std::isfinite(nx)) break;
    // Keep a step only when it improves the residual (near double roots Newton can wander).
    if (std::fabs(evalCubicD(a, b, c, d, nx)) >= std::fabs(f)) break;
    x = nx;
  }
  return x;
}

// Real roots of a x² + b x + c, stable form; returns the count.
int solveQuadratic(double a, double b, double c, double roots[2]) {
  if (a == 0.0) {
    if (b == 0.0) return 0;
    roots[0] = -c / b;
    return 1;
  }
  const double disc = b * b - 4.0 * a * c;
  if (disc < 0.0) return 0;
  if (disc == 0.0) {
    roots[0] = -b / (2.0 * a);
    return 1;
  }
  const double sq = std::sqrt(disc);
  const double q = -0.5 * (b + (b >= 0.0 ? sq : -sq));
  roots[0] = q / a;
  roots[1] = q != 0.0 ? c / q : roots[0];
  return 2;
}

// The real root of largest magnitude of the monic cubic x³ + A x² + B x + C (Cardano for one
// real root, Viète's trigonometric form for three).
double largestRoot(double A, double B, double C) {
  const double sqA = A * A;
  const double p = (1.0 / 3.0) * (-(1.0 / 3.0) * sqA + B);
  const double q = 0.5 * ((2.0 / 27.0) * A * sqA - (1.0 / 3.0) * A * B + C);
  const double cbP = p * p * p;
  const double D = q * q + cbP;
  const double sub = (1.0 / 3.0) * A;
  if (D < 0.0) {
    const double phi = (1.0 / 3.0) * std::acos(std::clamp(-q / std::sqrt(-cbP), -1.0, 1.0));
    const double t = 2.0 * std::sqrt(-p);
    const double r[3] = {t * std::cos(phi) - sub, -t * std::cos(phi + M_PI / 3.0) - sub,
                         -t * std::cos(phi - M_PI / 3.0) - sub};
    double best = r[0];
    for (double x : r)
      if (std::fabs(x) > std::fabs(best)) best = x;
    return best;
  }
  const double sqD = std::sqrt(D);
  // u³ = −q + √D with the sign that avoids cancellation; v = −p/u.
  const double u = std::cbrt(q > 0.0 ? -q - sqD : -q + sqD);
  const double v = u != 0.0 ? -p / u : 0.0;
  return u + v - sub;
}

}  // namespace

int solveCubic(double a, double b, double c, double d, double roots[3]) {
  int n = 0;
  if (a == 0.0 || !std::isfinite(b / a) || !std::isfinite(c / a) || !std::isfinite(d / a)) {
    n = solveQuadratic(b, c, d, roots);
  } else {
    const double r = polish(a, b, c, d, largestRoot(b / a, c / a, d / a));
    roots[n++] = r;
    // Deflate a x³ + b x² + c x + d = (x − r)(A x² + B x + C). r is the largest root, so
    // divide from the constant term up ("backward"), the stable direction for it: forward
    // deflation (A = a, B = b + a r) cancels catastrophically when a is rounding noise and
    // r ≈ −b/a is huge, which happens in cells where the cubic term should vanish.
    double A, B, C;
    if (r != 0.0) {
      C = -d / r;
      B = (C - c) / r;
      A = (B - b) / r;
    } else {
      A = a;
      B = b;
      C = c;
    }
    double q[2];
    const int m = solveQuadratic(A, B, C, q);
    for (int i = 0; i < m; ++i) roots[n++] = q[i];
  }
  for (int i = 0; i < n; ++i) roots[i] = polish(a, b, c, d, roots[i]);
  std::sort(roots, roots + n);
  return n;
}

}  // namespace brickray::render
