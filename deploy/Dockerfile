# syntax=docker/dockerfile:1
# The rpgpe image: rpgpe-coordinator, rpgpe-worker and the rpgpe CLI on Debian 12.
# Build from the repository root (the build context):
#   docker build -f deploy/Dockerfile -t rpgpe .
# The image has no ENTRYPOINT: the command names the binary (docker-compose.yml, k8s/).
# tests/deploy_test.py keeps this file consistent with the build and the binaries' flags.

# --- build stage: the same scripts as on a Debian 12 machine ---
FROM debian:bookworm-slim AS build
WORKDIR /src
# The dependencies first, so that a source change does not re-run apt. --build-only: the
# compilers and libraries of the three binaries, not the test and plotting tools.
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN deploy/install-deps.sh --build-only
# Only what the build reads, so that editing docs/, tests/ or deploy/ keeps the compile cached.
COPY CMakeLists.txt ./
COPY cmake cmake
COPY proto proto
COPY common common
COPY service service
COPY transport transport
COPY daemon daemon
COPY server server
COPY worker worker
COPY experiments experiments
COPY client client
COPY python python
COPY examples examples
COPY docs/brush docs/brush
# Only the three binaries (no tests, no Python SDK venv), with deploy/build.sh's optimization
# (RelWithDebInfo's -O2 -DNDEBUG) but no debug info, which nobody reads in the image and which
# takes a third of the compile time. Symbols stay, for readable stack traces.
RUN cmake -S . -B /build -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
      -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O2 -DNDEBUG" -DCMAKE_C_FLAGS_RELWITHDEBINFO="-O2 -DNDEBUG" \
      -DRPGPE_BUILD_TESTS=OFF -DRPGPE_PYTHON_SDK=OFF \
 && cmake --build /build -j "$(nproc)" --target rpgpe rpgpe-coordinator rpgpe-worker
# deploy/publish-image.sh passes the version it tags the image with: refuse to label a build
# with a version its binaries do not print.
ARG RPGPE_VERSION=""
RUN for b in rpgpe rpgpe-coordinator rpgpe-worker; do \
      v="$(/build/bin/$b --version)"; \
      if [ -n "$RPGPE_VERSION" ] && [ "$v" != "$b $RPGPE_VERSION" ]; then \
        echo "Dockerfile: $b --version prints '$v', the build argument says $RPGPE_VERSION" >&2; \
        exit 1; \
      fi; \
    done

# --- runtime stage ---
FROM debian:bookworm-slim
# OCI labels (deploy/publish-image.sh sets the arguments; deploy/README.md "Publishing").
ARG RPGPE_VERSION=""
ARG RPGPE_REVISION=""
LABEL org.opencontainers.image.title="rpgpe" \
      org.opencontainers.image.description="Coordinator, rollout worker and CLI of rpgpe (variance-regularized PGPE, Zhao et al. 2015)" \
      org.opencontainers.image.version="${RPGPE_VERSION}" \
      org.opencontainers.image.revision="${RPGPE_REVISION}" \
      org.opencontainers.image.base.name="docker.io/library/debian:bookworm-slim"
# Exactly the Debian packages that own the shared libraries `ldd` lists for the three binaries
# (libc6 and libgcc-s1 are essential, so in the base image already).
RUN apt-get update \
 && DEBIAN_FRONTEND=noninteractive apt-get install -y --no-install-recommends \
      libabsl20220623 \
      libbrotli1 \
      libc-ares2 \
      libcpp-httplib0.11 \
      libfmt9 \
      libgrpc++1.51 \
      libgrpc29 \
      libpng16-16 \
      libprotobuf32 \
      libre2-9 \
      libspdlog1.10 \
      libsqlite3-0 \
      libssl3 \
      libstdc++6 \
      zlib1g \
 && rm -rf /var/lib/apt/lists/*
RUN groupadd --system --gid 10001 rpgpe \
 && useradd --system --uid 10001 --gid rpgpe --home-dir /var/lib/rpgpe --no-create-home \
      --shell /usr/sbin/nologin rpgpe \
 && install -d -o rpgpe -g rpgpe -m 0750 /var/lib/rpgpe
COPY --from=build /build/bin/rpgpe /build/bin/rpgpe-coordinator /build/bin/rpgpe-worker /usr/local/bin/
# The coordinator's job store (--db /var/lib/rpgpe/jobs.db): mount a volume here.
WORKDIR /var/lib/rpgpe
# rpgpe:rpgpe, by number so that Kubernetes' runAsNonRoot can verify it is not root.
USER 10001:10001
# 50051 coordinator gRPC (workers dial it: they listen on nothing), 8081 plaintext health
# (--health-listen).
EXPOSE 50051 8081
CMD ["rpgpe", "--help"]
