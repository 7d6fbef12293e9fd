# brickray_render: the render core. Pure library: no gRPC, no protobuf (DESIGN.md).
add_library(brickray_render
  in_memory_brick_source.cpp
  iso_intersect.cpp
  renderer.cpp
  frame_renderer.cpp
  volume_tracer.cpp
  store_brick_source.cpp
)
target_link_libraries(brickray_render PUBLIC brickray_common TBB::tbb PRIVATE nlohmann_json::nlohmann_json)
