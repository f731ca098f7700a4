# S3 server for the distributed deployment: versitygw (Apache-2.0), built from the Go module proxy.
# It is the same server the integration tests run; MinIO, Ceph RGW or AWS S3 are drop-in via PHASECAT_STORE_URL.
#   docker build -t phasecat-s3 deploy/versitygw
FROM golang:1.23-bookworm AS build
ARG VERSITYGW_VERSION=v1.8.0
ENV CGO_ENABLED=0 GOFLAGS=-mod=mod
RUN go install github.com/versity/versitygw/cmd/versitygw@${VERSITYGW_VERSION}

FROM debian:bookworm-slim
RUN apt-get update && apt-get install -y --no-install-recommends ca-certificates wget \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10002 --home-dir /data --create-home versity
COPY --from=build /go/bin/versitygw /usr/local/bin/versitygw
USER versity
VOLUME ["/data"]
EXPOSE 7070
# ROOT_ACCESS_KEY and ROOT_SECRET_KEY come from the environment (never baked into the image).
ENTRYPOINT ["versitygw", "--port", ":7070", "posix", "/data"]
