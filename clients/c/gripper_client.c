/* A gripperd client in C with libzmq (docs/protocol.md, "Other languages"): the status, a grip,
 * one telemetry block.  The same steps as the MATLAB and LabVIEW snippets of docs/protocol.md.
 *
 *   gripper_client [COMMAND_ENDPOINT [TELEMETRY_ENDPOINT [FORCE_N]]]
 *
 * defaults: tcp://127.0.0.1:5555, tcp://127.0.0.1:5556, 1e-05.  Prints one line per step,
 * exits 0 on success, 3 when the daemon refuses a command, 4 when it does not answer.
 * Build: make (needs libzmq3-dev). */
#include <inttypes.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <zmq.h>

#define TIMEOUT_MS 5000
#define HEADER_BYTES 24 /* topic (4) + magic (4) + version, n_cols (2 + 2) + n_rows (4) + seq (8) */

static uint16_t le16(const unsigned char *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static uint32_t le32(const unsigned char *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

static uint64_t le64(const unsigned char *p) {
    return (uint64_t)le32(p) | ((uint64_t)le32(p + 4) << 32);
}

static double le_double(const unsigned char *p) {
    uint64_t bits = le64(p);
    double d;
    memcpy(&d, &bits, sizeof d);
    return d;
}

/* One request, one reply (a DEALER socket: the reply is one frame); 0 ok, 3 refused, 4 none. */
static int request(void *sock, const char *json, char *reply, size_t size) {
    if (zmq_send(sock, json, strlen(json), 0) < 0) {
        fprintf(stderr, "gripper_client: send: %s\n", zmq_strerror(zmq_errno()));
        return 4;
    }
    zmq_pollitem_t item = {sock, 0, ZMQ_POLLIN, 0};
    if (zmq_poll(&item, 1, TIMEOUT_MS) <= 0) {
        fprintf(stderr, "gripper_client: no answer within %d ms\n", TIMEOUT_MS);
        return 4;
    }
    int n = zmq_recv(sock, reply, size - 1, 0);
    if (n < 0) {
        fprintf(stderr, "gripper_client: recv: %s\n", zmq_strerror(zmq_errno()));
        return 4;
    }
    reply[(size_t)n < size - 1 ? (size_t)n : size - 1] = '\0';
    return strstr(reply, "\"ok\": true") != NULL ? 0 : 3;
}

int main(int argc, char **argv) {
    const char *command = argc > 1 ? argv[1] : "tcp://127.0.0.1:5555";
    const char *telemetry = argc > 2 ? argv[2] : "tcp://127.0.0.1:5556";
    double force = argc > 3 ? strtod(argv[3], NULL) : 1e-5;
    int linger = 0, rc = 0;
    char json[256];
    static char reply[65536];
    static unsigned char frame[1 << 20];

    void *ctx = zmq_ctx_new();
    void *req = zmq_socket(ctx, ZMQ_DEALER);
    void *sub = zmq_socket(ctx, ZMQ_SUB);
    zmq_setsockopt(req, ZMQ_LINGER, &linger, sizeof linger);
    zmq_setsockopt(sub, ZMQ_LINGER, &linger, sizeof linger);
    zmq_setsockopt(sub, ZMQ_SUBSCRIBE, "TLM\0", 4); /* telemetry blocks only */
    if (zmq_connect(req, command) != 0 || zmq_connect(sub, telemetry) != 0) {
        fprintf(stderr, "gripper_client: connect: %s\n", zmq_strerror(zmq_errno()));
        rc = 2;
        goto out;
    }

    /* 1. status */
    rc = request(req, "{\"v\": 1, \"id\": 1, \"cmd\": \"status\"}", reply, sizeof reply);
    printf("status: %s\n", reply);
    if (rc != 0) goto out;

    /* 2. grip */
    snprintf(json, sizeof json, "{\"v\": 1, \"id\": 2, \"cmd\": \"grip\", \"force_N\": %.17g}",
             force);
    rc = request(req, json, reply, sizeof reply);
    printf("grip: %s\n", reply);
    if (rc != 0) goto out;

    /* 3. one telemetry block: header, then n_rows x n_cols little-endian doubles */
    zmq_pollitem_t item = {sub, 0, ZMQ_POLLIN, 0};
    if (zmq_poll(&item, 1, TIMEOUT_MS) <= 0) {
        fprintf(stderr, "gripper_client: no telemetry within %d ms\n", TIMEOUT_MS);
        rc = 4;
        goto out;
    }
    int n = zmq_recv(sub, frame, sizeof frame, 0);
    if (n < HEADER_BYTES || memcmp(frame, "TLM\0", 4) != 0 || memcmp(frame + 4, "GRPT", 4) != 0) {
        fprintf(stderr, "gripper_client: not a telemetry frame (%d bytes)\n", n);
        rc = 1;
        goto out;
    }
    uint16_t version = le16(frame + 8), n_cols = le16(frame + 10);
    uint32_t n_rows = le32(frame + 12);
    uint64_t first = le64(frame + 16);
    if ((size_t)n != HEADER_BYTES + (size_t)8 * n_cols * n_rows || n_cols < 9 || n_rows == 0) {
        fprintf(stderr, "gripper_client: frame length %d does not match its header\n", n);
        rc = 1;
        goto out;
    }
    const unsigned char *row = frame + HEADER_BYTES; /* the first row */
    printf("telemetry: version %u, %u rows of %u columns, first seq %" PRIu64
           ", seq %.0f, t_s %.17g, state %.0f, force_meas_N %.17g, voltage_cmd_V %.17g\n",
           version, n_rows, n_cols, first, le_double(row), le_double(row + 8),
           le_double(row + 16), le_double(row + 32), le_double(row + 64));
out:
    zmq_close(req);
    zmq_close(sub);
    zmq_ctx_term(ctx);
    return rc;
}
