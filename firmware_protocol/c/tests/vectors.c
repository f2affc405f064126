/* Parser for the shared line-based test vectors. Strict: any malformed line is an error. */
#include "vectors.h"

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static char *read_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    char *buf;
    long n;
    if (f == NULL) {
        return NULL;
    }
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fclose(f);
        return NULL;
    }
    buf = malloc((size_t)n + 1);
    if (buf != NULL && fread(buf, 1, (size_t)n, f) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    if (buf != NULL) {
        buf[n] = '\0';
    }
    fclose(f);
    return buf;
}

static int hexval(int c)
{
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
}

/* "-" means empty. Returns 0 on success. */
static int parse_hex(const char *s, uint8_t **out, size_t *len)
{
    size_t n = strlen(s), i;
    if (strcmp(s, "-") == 0) {
        *out = malloc(1);
        *len = 0;
        return *out == NULL;
    }
    if (n % 2 != 0) {
        return 1;
    }
    *out = malloc(n / 2 + 1);
    if (*out == NULL) {
        return 1;
    }
    for (i = 0; i < n / 2; i++) {
        int hi = hexval(s[2 * i]), lo = hexval(s[2 * i + 1]);
        if (hi < 0 || lo < 0) {
            free(*out);
            *out = NULL;
            return 1;
        }
        (*out)[i] = (uint8_t)(hi * 16 + lo);
    }
    *len = n / 2;
    return 0;
}

static int parse_ulong(const char *s, unsigned long *v)
{
    char *end;
    if (s == NULL || *s == '\0' || !isdigit((unsigned char)*s)) {
        return 1;
    }
    *v = strtoul(s, &end, 10);
    return *end != '\0';
}

/* Splits a line in place into at most max space-separated words; returns the count. */
static int split_words(char *line, char **words, int max)
{
    int n = 0;
    char *p = line;
    while (*p != '\0') {
        while (*p == ' ' || *p == '\t' || *p == '\r') *p++ = '\0';
        if (*p == '\0') break;
        if (n == max) return max + 1;
        words[n++] = p;
        while (*p != '\0' && *p != ' ' && *p != '\t' && *p != '\r') p++;
    }
    return n;
}

/* The next line worth parsing (neither blank nor a comment), split in place into at most max words; returns the
 * word count, or 0 at the end of the text. */
static int next_words(char **cursor, long *lineno, char **words, int max)
{
    while (*cursor != NULL) {
        char *line = *cursor, *end = strchr(line, '\n');
        int nw;
        if (end != NULL) *end++ = '\0';
        *cursor = end;
        (*lineno)++;
        if (line[0] == '#') continue;
        nw = split_words(line, words, max);
        if (nw > 0) return nw;
    }
    return 0;
}

/* Grows *array (of *n items of `size` bytes) by one zeroed item and returns it, or NULL when out of memory. */
static void *append_zeroed(void *array_ptr, long *n, size_t size)
{
    void **array = array_ptr;
    char *grown = realloc(*array, size * (size_t)(*n + 1));
    if (grown == NULL) return NULL;
    *array = grown;
    memset(grown + size * (size_t)*n, 0, size);
    return grown + size * (size_t)(*n)++;
}

#define FAIL(msg)                                                      \
    do {                                                               \
        fprintf(stderr, "%s:%ld: %s\n", path, lineno, msg);            \
        goto fail;                                                     \
    } while (0)

long load_frame_vectors(const char *path, frame_vector **out)
{
    char *text = read_file(path), *cursor = text, *w[6];
    frame_vector *v = NULL, *cur = NULL;
    long n = 0, lineno = 0;
    int nw;

    if (text == NULL) {
        fprintf(stderr, "%s: cannot read the file\n", path);
        return -1;
    }
    while ((nw = next_words(&cursor, &lineno, w, 5)) > 0) {
        if (strcmp(w[0], "vector") == 0) {
            if (cur != NULL || nw != 2) FAIL("'vector <name>' expected (previous vector not ended?)");
            if ((cur = append_zeroed(&v, &n, sizeof *v)) == NULL) FAIL("out of memory");
            strncpy(cur->name, w[1], sizeof cur->name - 1);
        } else if (cur == NULL) {
            FAIL("line outside a 'vector' block");
        } else if (strcmp(w[0], "stream") == 0) {
            if (nw != 2 || cur->stream != NULL || parse_hex(w[1], &cur->stream, &cur->stream_len))
                FAIL("bad 'stream <hex>' line");
        } else if (strcmp(w[0], "split") == 0) {
            unsigned long k;
            size_t *grown;
            if (nw != 2 || parse_ulong(w[1], &k)) FAIL("bad 'split <k>' line");
            grown = realloc(cur->splits, sizeof *grown * (cur->nsplits + 1));
            if (grown == NULL) FAIL("out of memory");
            cur->splits = grown;
            cur->splits[cur->nsplits++] = (size_t)k;
        } else if (strcmp(w[0], "frame") == 0) {
            unsigned long type, seq;
            vec_frame *grown;
            if (nw != 4 || parse_ulong(w[1], &type) || parse_ulong(w[2], &seq) || type > 255 ||
                seq > 255)
                FAIL("bad 'frame <type> <seq> <hex>' line");
            grown = realloc(cur->frames, sizeof *grown * (cur->nframes + 1));
            if (grown == NULL) FAIL("out of memory");
            cur->frames = grown;
            grown = &cur->frames[cur->nframes];
            grown->type = (unsigned)type;
            grown->seq = (unsigned)seq;
            if (parse_hex(w[3], &grown->payload, &grown->len)) FAIL("bad frame payload hex");
            cur->nframes++;
        } else if (strcmp(w[0], "counts") == 0) {
            if (nw != 4 || parse_ulong(w[1], &cur->counts[0]) ||
                parse_ulong(w[2], &cur->counts[1]) || parse_ulong(w[3], &cur->counts[2]))
                FAIL("bad 'counts <crc> <framing> <oversize>' line");
            cur->has_counts = 1;
        } else if (strcmp(w[0], "end") == 0) {
            if (cur->stream == NULL || !cur->has_counts) FAIL("vector lacks 'stream' or 'counts'");
            cur = NULL;
        } else {
            FAIL("unknown keyword");
        }
    }
    if (cur != NULL) {
        lineno = 0;
        FAIL("file ends inside a vector");
    }
    free(text);
    *out = v;
    return n;
fail:
    free(text);
    free_frame_vectors(v, n);
    return -1;
}

long load_record_vectors(const char *path, record_vector **out)
{
    char *text = read_file(path), *cursor = text, *w[4];
    record_vector *v = NULL, *cur = NULL;
    long n = 0, lineno = 0;
    int nw;

    if (text == NULL) {
        fprintf(stderr, "%s: cannot read the file\n", path);
        return -1;
    }
    while ((nw = next_words(&cursor, &lineno, w, 3)) > 0) {
        if (strcmp(w[0], "record") == 0) {
            if (cur != NULL || nw != 2) FAIL("'record <name>' expected (previous record not ended?)");
            if ((cur = append_zeroed(&v, &n, sizeof *v)) == NULL) FAIL("out of memory");
            strncpy(cur->name, w[1], sizeof cur->name - 1);
        } else if (cur == NULL) {
            FAIL("line outside a 'record' block");
        } else if (strcmp(w[0], "hex") == 0) {
            if (nw != 2 || cur->bytes != NULL || parse_hex(w[1], &cur->bytes, &cur->len))
                FAIL("bad 'hex <hex>' line");
        } else if (strcmp(w[0], "expect") == 0) {
            if (nw != 2 || (strcmp(w[1], "ok") && strcmp(w[1], "bad_crc") &&
                            strcmp(w[1], "bad_length") && strcmp(w[1], "out_of_range")))
                FAIL("bad 'expect <ok|bad_crc|bad_length|out_of_range>' line");
            strncpy(cur->expect, w[1], sizeof cur->expect - 1);
        } else if (strcmp(w[0], "end") == 0) {
            if (cur->bytes == NULL || cur->expect[0] == '\0') FAIL("record lacks 'hex' or 'expect'");
            cur = NULL;
        } else {
            FAIL("unknown keyword");
        }
    }
    if (cur != NULL) {
        lineno = 0;
        FAIL("file ends inside a record");
    }
    free(text);
    *out = v;
    return n;
fail:
    free(text);
    free_record_vectors(v, n);
    return -1;
}

void free_frame_vectors(frame_vector *v, long n)
{
    long i;
    size_t k;
    for (i = 0; i < n; i++) {
        free(v[i].stream);
        free(v[i].splits);
        for (k = 0; k < v[i].nframes; k++) free(v[i].frames[k].payload);
        free(v[i].frames);
    }
    free(v);
}

void free_record_vectors(record_vector *v, long n)
{
    long i;
    for (i = 0; i < n; i++) free(v[i].bytes);
    free(v);
}
