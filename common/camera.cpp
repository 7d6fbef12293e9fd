#include "common/camera.h"

#include <cmath>

namespace brickray {

Result<Camera> Camera::create(const CameraDesc& desc, int width, int height) {
  if (width < 1 || height < 1)
    return invalidArgument("image size must be at least 1x1, got " + std::to_string(width) + "x" +
                           std::to_string(height));
  Camera c;
  c.desc_ = desc;
  c.width_ = width;
  c.height_ = height;
  const Vec3d fwd = desc.lookAt - desc.eye;
  const double fl = length(fwd);
  if (!(fl > 0.0) || !std::isfinite(fl)) return invalidArgument("camera.lookAt must differ from camera.eye");
  c.f_ = fwd / fl;
  const Vec3d r = cross(c.f_, desc.up);
  const double rl = length(r);
  if (!(rl > 1e-12 * length(desc.up)) || !std::isfinite(rl))
    return invalidArgument("camera.up must not be zero or parallel to the view direction");
  c.r_ = r / rl;
  c.u_ = cross(c.r_, c.f_);
  c.aspect_ = double(width) / double(height);
  if (desc.type == CameraDesc::Type::kPerspective) {
    if (!(desc.fovy > 0.0 && desc.fovy < 180.0))
      return invalidArgument("camera.fovy must be in (0, 180) degrees, got " + std::to_string(desc.fovy));
    c.halfH_ = std::tan(desc.fovy * M_PI / 360.0);
  } else {
    if (!(desc.height > 0.0) || !std::isfinite(desc.height))
      return invalidArgument("camera.height must be positive, got " + std::to_string(desc.height));
    c.halfH_ = desc.height / 2.0;
  }
  return c;
}

Ray Camera::generateRay(int px, int py) const {
  const double sx = (2.0 * (px + 0.5) / width_ - 1.0) * halfH_ * aspect_;
  const double sy = (1.0 - 2.0 * (py + 0.5) / height_) * halfH_;
  if (desc_.type == CameraDesc::Type::kPerspective) return {desc_.eye, normalize(f_ + sx * r_ + sy * u_)};
  return {desc_.eye + sx * r_ + sy * u_, f_};
}

CameraDesc orbitCamera(const CameraDesc& c, int i, int n) {
  CameraDesc o = c;
  const double th = 2.0 * 3.14159265358979323846 * double(i) / double(n);
  const Vec3d k = c.up / length(c.up);
  const Vec3d v = c.eye - c.lookAt;
  const Vec3d r = v * std::cos(th) + cross(k, v) * std::sin(th) + k * (dot(k, v) * (1.0 - std::cos(th)));
  o.eye = c.lookAt + r;
  return o;
}

}  // namespace brickray
