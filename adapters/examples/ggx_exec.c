/*
 * ggx_exec.c -- the example GGX (ggx_bsdf.c) behind bsdfcheck's process protocol, version 1
 * (docs/process-protocol.md): --adapter exec:path/to/ggx_exec.
 *
 *   cc -O2 -o ggx_exec ggx_exec.c ggx_bsdf.c -lm            (add -DPLANTED_BUG for the buggy one)
 *
 * stdin/stdout carry the binary protocol (little-endian); stderr is free for diagnostics, and
 * bsdfcheck shows its tail when something goes wrong.
 */
#include "bsdfcheck.h"

#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define PROTOCOL_VERSION 1
static const char MAGIC[8] = {'B', 'S', 'D', 'F', 'C', 'H', 'K', '\0'};

enum { OP_CLOSE = 0, OP_SAMPLE = 1, OP_EVAL = 2, OP_PDF = 3 };

static int read_all(void *buf, size_t n) { return fread(buf, 1, n, stdin) == n; }
static int write_all(const void *buf, size_t n) { return fwrite(buf, 1, n, stdout) == n; }

static int little_endian(void) { uint16_t x = 1; return *(uint8_t *)&x == 1; }

static void put_u32(uint32_t v) { write_all(&v, 4); }
static void put_u64(uint64_t v) { write_all(&v, 8); }

static void reply_error(uint32_t op, const char *msg) {
    put_u32(1);
    put_u32(op);
    put_u64((uint64_t)strlen(msg));
    write_all(msg, strlen(msg));
    fflush(stdout);
}

int main(void) {
    char magic[8], err[512] = "";
    uint32_t version, len;
    char *json;
    bsdfcheck_state *state;
    const char *name;
    double *in = NULL, *out = NULL;
    size_t cap = 0;

    if (!little_endian()) { fprintf(stderr, "ggx_exec: this example assumes a little-endian host\n"); return 2; }
    if (!read_all(magic, 8) || memcmp(magic, MAGIC, 8) != 0) {
        fprintf(stderr, "ggx_exec: bad handshake magic (expected \"BSDFCHK\\0\")\n");
        return 2;
    }
    if (!read_all(&version, 4) || !read_all(&len, 4) || len > (1u << 20)) {
        fprintf(stderr, "ggx_exec: truncated handshake\n");
        return 2;
    }
    json = (char *)calloc(len + 1, 1);
    if (!json || !read_all(json, len)) { fprintf(stderr, "ggx_exec: truncated material JSON\n"); return 2; }
    write_all(MAGIC, 8);
    put_u32(PROTOCOL_VERSION);
    if (version != PROTOCOL_VERSION) {
        snprintf(err, sizeof err, "protocol version %u is not supported (this program speaks %d)",
                 (unsigned)version, PROTOCOL_VERSION);
        state = NULL;
    } else {
        state = bsdfcheck_init(json, err, sizeof err);
    }
    name = state ? bsdfcheck_name() : err;
    put_u32(state ? 0 : (version != PROTOCOL_VERSION ? 2 : 1)); /* 1: material rejected, 2: other */
    put_u32((uint32_t)strlen(name));
    write_all(name, strlen(name));
    fflush(stdout);
    free(json);
    if (!state) return 1;

    for (;;) {
        uint32_t op, reserved;
        uint64_t n;
        size_t n_in, n_out;
        int rc;
        if (!read_all(&op, 4) || !read_all(&reserved, 4) || !read_all(&n, 8)) break; /* parent went away */
        if (op == OP_CLOSE) break;
        if (op != OP_SAMPLE && op != OP_EVAL && op != OP_PDF) { reply_error(op, "unknown op"); continue; }
        n_in = (size_t)n * (op == OP_SAMPLE ? 5 : 6);
        n_out = (size_t)n * (op == OP_SAMPLE ? 5 : 1);
        if (n_in + n_out > cap) {
            cap = n_in + n_out;
            free(in);
            in = (double *)malloc(cap * sizeof(double));
            out = in + n_in;
            if (!in) { fprintf(stderr, "ggx_exec: out of memory for n = %llu\n", (unsigned long long)n); return 3; }
        }
        out = in + n_in;
        if (!read_all(in, n_in * sizeof(double))) { fprintf(stderr, "ggx_exec: truncated request\n"); return 2; }
        if (op == OP_SAMPLE)
            rc = bsdfcheck_sample(state, (int64_t)n, in, in + 3 * n, out, out + 3 * n, out + 4 * n);
        else if (op == OP_EVAL)
            rc = bsdfcheck_eval(state, (int64_t)n, in, in + 3 * n, out);
        else
            rc = bsdfcheck_pdf(state, (int64_t)n, in, in + 3 * n, out);
        if (rc != 0) { reply_error(op, bsdfcheck_last_error(state)); continue; }
        put_u32(0);
        put_u32(op);
        put_u64(n);
        write_all(out, n_out * sizeof(double));
        fflush(stdout);
    }
    bsdfcheck_release(state);
    free(in);
    return 0;
}
