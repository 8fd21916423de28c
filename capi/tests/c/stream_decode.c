/* Streams a .fsk file through the C ABI in pushes of PIECE bytes, taking out every frame as
 * soon as it decodes, and writes the frames as raw little-endian float32 (frame-major, N x 3
 * each) to OUT. Exit status: 0 when the whole file decoded, 2 when the decoder refused it
 * (after writing every frame before the error; the message goes to stderr), 1 on a usage or
 * I/O error.
 *
 *     cc -std=c99 -Iinclude tests/c/stream_decode.c libflatskin_capi.a -lpthread -ldl -lm
 *     ./a.out IN.fsk OUT.f32 PIECE
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "flatskin.h"

static int fail(FskDecoder *d, const char *what) {
    char message[512];
    size_t len = fsk_error(d, (uint8_t *)message, sizeof message - 1);
    message[len < sizeof message - 1 ? len : sizeof message - 1] = 0;
    fprintf(stderr, "%s: %s\n", what, message);
    return 2;
}

/* Writes every frame the decoder has; returns FSK_NEED_DATA, FSK_END or FSK_ERROR. */
static int64_t drain(FskDecoder *d, float **frame, size_t *len, FILE *out) {
    for (;;) {
        if (*frame == NULL) {
            uint32_t header[8];
            int64_t got = fsk_header(d, header);
            if (got != 0) return got;
            *len = 3 * (size_t)header[0];
            *frame = malloc(*len * sizeof(float));
            if (*frame == NULL) return FSK_ERROR;
        }
        int64_t p = fsk_next_frame(d, *frame, *len);
        if (p < 0) return p;
        if (fwrite(*frame, sizeof(float), *len, out) != *len) return FSK_ERROR;
    }
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s IN.fsk OUT.f32 PIECE\n", argv[0]);
        return 1;
    }
    size_t piece = (size_t)strtoul(argv[3], NULL, 10);
    FILE *in = fopen(argv[1], "rb");
    FILE *out = fopen(argv[2], "wb");
    if (in == NULL || out == NULL || piece == 0) {
        fprintf(stderr, "cannot open %s or %s, or PIECE is 0\n", argv[1], argv[2]);
        return 1;
    }
    FskDecoder *d = fsk_decoder_new(0);
    uint8_t *bytes = malloc(piece);
    float *frame = NULL;
    size_t len = 0;
    int status = 0;
    size_t n;
    while (status == 0 && (n = fread(bytes, 1, piece, in)) > 0) {
        if (fsk_push(d, bytes, n) != 0) {
            drain(d, &frame, &len, out);
            status = fail(d, "push");
        } else if (drain(d, &frame, &len, out) == FSK_ERROR) {
            status = fail(d, "frame");
        }
    }
    if (status == 0) {
        if (fsk_finish(d) != 0) {
            drain(d, &frame, &len, out);
            status = fail(d, "finish");
        } else if (drain(d, &frame, &len, out) != FSK_END) {
            status = fail(d, "end");
        }
    }
    free(frame);
    free(bytes);
    fsk_decoder_free(d);
    fclose(in);
    if (fclose(out) != 0) return 1;
    return status;
}
