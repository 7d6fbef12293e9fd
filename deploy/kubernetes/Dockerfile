# The brickray image: Debian 12 with the packages of scripts/setup_deps.sh, built in one stage
# and run from a slim second stage with the run-time libraries only.
#   docker build -f deploy/kubernetes/Dockerfile -t registry.example.org/brickray:0.1.0 .
FROM debian:12 AS build
WORKDIR /src
COPY . .
RUN apt-get update -qq && bash scripts/setup_deps.sh && \
    cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release -DBRICKRAY_BUILD_TESTS=OFF \
      -DBRICKRAY_BUILD_BENCHMARKS=OFF && \
    cmake --build build --target brickray brickray-master brickray-worker brickray-dataserver

FROM debian:12
# The same packages (their run-time libraries come with them) and openssl for certificates.
COPY scripts/setup_deps.sh /tmp/setup_deps.sh
RUN apt-get update -qq && bash /tmp/setup_deps.sh openssl && rm -rf /var/lib/apt/lists/* /tmp/setup_deps.sh
COPY --from=build /src/build/bin/brickray /src/build/bin/brickray-master /src/build/bin/brickray-worker \
     /src/build/bin/brickray-dataserver /usr/local/bin/
RUN useradd --system --uid 10001 brickray
USER 10001
ENTRYPOINT []
