# brickray_study: `brickray study` (the speed/accuracy trade measured: knob sweeps, errors
# against a reference, Pareto fronts, verdict) and error-budgeted rendering (quality models).
# On top of the render core; no gRPC.
add_library(brickray_study study.cpp metrics.cpp report.cpp quality.cpp plot.cpp)
target_include_directories(brickray_study PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(brickray_study PUBLIC brickray_render brickray_common nlohmann_json::nlohmann_json PRIVATE TBB::tbb)
