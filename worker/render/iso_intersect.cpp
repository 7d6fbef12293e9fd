#include "worker/render/iso_intersect.h"

#include <algorithm>
#include <cmath>

namespace brickray::render {

namespace {

double polish(double a, double b, double c, double d, double x) {
  for (int i = 0; i < 2; ++i) {
    const double f = ((a * x + b) * x + c) * x + d;
    const double df = (3.0 * a * x + 2.0 * b) * x + c;
    if (df == 0.0 || !std::isfinite(df)) break;
    const double nx = x - f / df;
    if (!std::isfinite(nx)) break;
    // Keep the step only when it improves the residual (near double roots Newton can wander).
    const double nf = ((a * nx + b) * nx + c) * nx + d;
    if (std::fabs(nf) > std::fabs(f)) break;
    x = nx;
  }
  return x;
}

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
  double r0 = q / a, r1 = c / q;
  if (r0 > r1) std::swap(r0, r1);
  roots[0] = r0;
  roots[1] = r1;
  return 2;
}

}  // namespace

int solveCubic(double a, double b, double c, double d, double roots[3]) {
  // A tiny leading coefficient makes the normalised cubic blow up: treat it as a quadratic.
  const double scale = std::max({std::fabs(b), std::fabs(c), std::fabs(d)});
  if (std::fabs(a) <= 1e-12 * scale || a == 0.0) {
    const int n = solveQuadratic(b, c, d, roots);
    for (int i = 0; i < n; ++i) roots[i] = polish(a, b, c, d, roots[i]);
    std::sort(roots, roots + n);
    return n;
  }
  // Normal form x³ + A x² + B x + C, then x = y − A/3: y³ + p y + q = 0.
  const double A = b / a, B = c / a, C = d / a;
  const double sqA = A * A;
  const double p = (1.0 / 3.0) * (-(1.0 / 3.0) * sqA + B);
  const double q = 0.5 * ((2.0 / 27.0) * A * sqA - (1.0 / 3.0) * A * B + C);
  const double cbP = p * p * p;
  const double D = q * q + cbP;
  int n;
  if (D == 0.0) {
    if (q == 0.0) {
      roots[0] = 0.0;
      n = 1;
    } else {
      const double u = std::cbrt(-q);
      roots[0] = 2.0 * u;
      roots[1] = -u;
      n = 2;
    }
  } else if (D < 0.0) {
    const double phi = (1.0 / 3.0) * std::acos(std::clamp(-q / std::sqrt(-cbP), -1.0, 1.0));
    const double t = 2.0 * std::sqrt(-p);
    roots[0] = t * std::cos(phi);
    roots[1] = -t * std::cos(phi + M_PI / 3.0);
    roots[2] = -t * std::cos(phi - M_PI / 3.0);
    n = 3;
  } else {
    const double sqD = std::sqrt(D);
    const double u = std::cbrt(sqD - q);
    const double v = -std::cbrt(sqD + q);
    roots[0] = u + v;
    n = 1;
  }
  const double sub = (1.0 / 3.0) * A;
  for (int i = 0; i < n; ++i) roots[i] = polish(a, b, c, d, roots[i] - sub);
  std::sort(roots, roots + n);
  return n;
}

}  // namespace brickray::render
