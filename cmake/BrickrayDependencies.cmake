# Dependency lookup, one place. Only the libraries the modules built so far use are looked
# up; see ../shared/TOOLCHAIN.md for the order constraints (TBB before OpenVDB's module path).
find_package(Threads REQUIRED)
find_package(TBB CONFIG REQUIRED)
find_package(nlohmann_json 3 CONFIG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(OIIO REQUIRED IMPORTED_TARGET OpenImageIO>=2.4)
find_package(Imath CONFIG REQUIRED)
find_package(ZLIB REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(zstd CONFIG REQUIRED)
find_package(Protobuf REQUIRED)  # CMake's FindProtobuf
find_package(gRPC CONFIG REQUIRED)
find_package(embree 3 CONFIG REQUIRED)  # surfaces (worker/render/surfaces.h), built only for scenes with them
find_package(assimp CONFIG REQUIRED)    # PLY and OBJ meshes (common/mesh.h)
find_package(hwy CONFIG REQUIRED)  # Highway: the render core's SIMD kernels (dispatched at run time)
# OpenVDB's module path only after TBB is found (it carries its own FindTBB). Its FindOpenVDB
# sets BUILD_SHARED_LIBS ON as a side effect, which would turn brickray's libraries into
# shared ones: the setting is restored.
set(BRICKRAY_SAVED_BUILD_SHARED_LIBS "${BUILD_SHARED_LIBS}")
list(APPEND CMAKE_MODULE_PATH /usr/lib/x86_64-linux-gnu/cmake/OpenVDB)
find_package(OpenVDB REQUIRED)
set(BUILD_SHARED_LIBS "${BRICKRAY_SAVED_BUILD_SHARED_LIBS}")

# niftilib and teem ship broken CMake configs in Debian 12: find the libraries directly.
find_library(BRICKRAY_NIFTIIO_LIB niftiio REQUIRED)
find_library(BRICKRAY_ZNZ_LIB znz REQUIRED)
find_library(BRICKRAY_TEEM_LIB teem REQUIRED)
find_path(BRICKRAY_NIFTI_INCLUDE nifti1_io.h PATH_SUFFIXES nifti REQUIRED)
find_path(BRICKRAY_TEEM_INCLUDE teem/nrrd.h REQUIRED)

if(BRICKRAY_BUILD_TESTS)
  find_package(GTest REQUIRED)
endif()
if(BRICKRAY_BUILD_BENCHMARKS)
  find_package(benchmark CONFIG REQUIRED)
endif()
