// Pinhole and orthographic cameras, exactly as DESIGN.md defines the ray of pixel (px, py).
#pragma once

#include "common/error.h"
#include "common/vec.h"

namespace brickray {

// A ray in world space; dir is normalised, t is in world units from org.
struct Ray {
  Vec3d org;
  Vec3d dir;
};

struct CameraDesc {
  enum class Type { kPerspective, kOrthographic };
  Type type = Type::kPerspective;
  Vec3d eye{0, 0, 5};
  Vec3d lookAt{0, 0, 0};
  Vec3d up{0, 1, 0};
  double fovy = 45.0;   // perspective: vertical field of view, degrees
  double height = 2.0;  // orthographic: image-plane height, world units
};

class Camera {
 public:
  // Fails on a degenerate frame (eye == lookAt, up parallel to the view direction) or
  // fovy/height out of range, naming the field.
  static Result<Camera> create(const CameraDesc& desc, int width, int height);

  // The ray through the centre of pixel (px, py), origin top-left.
  Ray generateRay(int px, int py) const;

  const CameraDesc& desc() const { return desc_; }
  const Vec3d& forward() const { return f_; }
  const Vec3d& right() const { return r_; }
  const Vec3d& upVector() const { return u_; }
  // tan(fovy/2) (perspective) or height/2 (orthographic), and width/height.
  double halfHeight() const { return halfH_; }
  double aspect() const { return aspect_; }
  int width() const { return width_; }
  int height() const { return height_; }

 private:
  CameraDesc desc_;
  int width_ = 1, height_ = 1;
  Vec3d f_, r_, u_;
  double halfH_ = 1;  // tan(fovy/2) or height/2
  double aspect_ = 1;
};

// Frame i of an orbit of n: the eye turned about the axis through lookAt along up by 2πi/n
// (right-handed), lookAt and up kept. The CLI's --orbit and the client's orbits use it, so
// both render the same views.
CameraDesc orbitCamera(const CameraDesc& c, int i, int n);

}  // namespace brickray
