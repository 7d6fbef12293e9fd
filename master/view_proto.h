// The master's conversion of a client's ViewUpdate (proto/master.proto) into a ViewChange: used
// by master_service.cpp (the one place that converts the master's messages) and by the fuzz
// target that feeds client messages to a session as the service does.
#pragma once

#include "master.pb.h"

#include "master/session.h"

namespace brickray::master {

inline ViewChange viewChangeFromProto(const ::brickray::v1::ViewUpdate& v) {
  ViewChange c;
  auto vec = [](const ::brickray::v1::Vec3& p) { return Vec3d{p.x(), p.y(), p.z()}; };
  if (v.has_eye()) c.eye = vec(v.eye());
  if (v.has_look_at()) c.lookAt = vec(v.look_at());
  if (v.has_up()) c.up = vec(v.up());
  if (v.has_fovy()) c.fovy = v.fovy();
  if (v.has_height()) c.height = v.height();
  if (v.has_timestep()) c.timestep = v.timestep();
  return c;
}

}  // namespace brickray::master
