# syntax=docker/dockerfile:1
# The rpgpe image: rpgpe-coordinator, rpgpe-worker and the rpgpe CLI on Debian 12.
# Build from the repository root (the build context):
#   docker build -f deploy/Dockerfile -t rpgpe .
# The image has no ENTRYPOINT: the command names the binary (docker-compose.yml, k8s/).
# tests/deploy_test.py keeps this file consistent with the build and the binaries' flags.

# --- build stage: the same scripts as on a Debian 12 machine ---
FROM debian:bookworm-slim AS build
WORKDIR /src
# The dependencies first, so that a source change does not re-run apt.
COPY deploy/install-deps.sh deploy/install-deps.sh
RUN deploy/install-deps.sh
COPY . .
# deploy/build.sh builds everything (tests too); only the three binaries are kept. Their DWARF
# debug info is stripped (symbols stay, for readable stack traces).
RUN deploy/build.sh /build \
 && strip --strip-debug /build/bin/rpgpe /build/bin/rpgpe-coordinator /build/bin/rpgpe-worker

# --- runtime stage ---
FROM debian:bookworm-slim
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
