/*
 * board_emulator: a magcal sensor board in a host process, built on the C reference library.
 *
 * Speaks the protocol on a pseudo-terminal (--pty: the slave path is the first line of
 * stdout) or on stdin/stdout (--stdio). Streams SAMPLE frames from a recording CSV (magcal
 * recording format) converted to int16 counts with the scales it announces in IDENTITY,
 * keeps its calibration "flash" in a file, and can inject faults. Run with --help.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "magcal_board.h"

#define PROG "board_emulator"
#define SECTOR_SIZE 256u
#define FLASH_SIZE (2u * SECTOR_SIZE)
#define WRITE_SIZE 4u
#define TX_CAP 65536u
#define FAST_TX_LOW 1024u   /* --fast: make a sample only while less than this is queued */
#define RT_TX_HIGH 16384u   /* --realtime: a host this far behind loses samples, as on a UART */

static const float k_accel_scale = (float)(9.80665 / 8192.0);                /* +-4 g */
static const float k_gyro_scale = (float)(2000.0 / 32768.0 * 3.14159265358979323846 / 180.0);
static const float k_mag_scale = 0.15f;                                      /* uT per count */

static volatile sig_atomic_t g_stop;

static void on_signal(int sig)
{
    (void)sig;
    g_stop = 1;
}

static void die(const char *fmt, const char *arg)
{
    fprintf(stderr, PROG ": ");
    fprintf(stderr, fmt, arg);
    fprintf(stderr, "\n");
    exit(2);
}

/* ---- options ------------------------------------------------------------------------- */

typedef struct {
    int use_pty;
    int fast;
    const char *recording;
    const char *flash_path;
    double drop_bytes;
    double corrupt_frames;
    long die_in_commit;
    long die_in_reset;
    unsigned long long seed;
    const char *name;
    uint8_t uid[8];
} options;

static void usage(FILE *to)
{
    fprintf(to,
            "usage: " PROG " (--pty | --stdio) [--recording CSV] [--realtime | --fast]\n"
            "       [--flash PATH] [--drop-bytes P] [--corrupt-frames P] [--die-in-commit N]\n"
            "       [--die-in-reset N]\n"
            "       [--seed S] [--name NAME] [--uid HEX16]\n"
            "  --pty             open a pseudo-terminal, print its slave path as the first line\n"
            "  --stdio           speak the protocol on stdin/stdout\n"
            "  --recording CSV   magcal recording to stream (default: a still, level board)\n"
            "  --realtime/--fast stream at the recording's rate (default) or as fast as read\n"
            "  --flash PATH      calibration flash file (512 bytes, kept across runs)\n"
            "  --drop-bytes P    drop each byte, either direction, with probability P\n"
            "  --corrupt-frames P  flip a bit in each sent frame / drop each received request\n"
            "  --die-in-commit N exit with status 99 during the N-th flash step of the next\n"
            "                    commit (1 = sector erase, 2.. = 4-byte writes, generation last)\n"
            "  --die-in-reset N  exit with status 99 during the N-th flash step of the next\n"
            "                    factory reset (1 = erase of the slot not in force, 2 = the other)\n");
}

static double parse_probability(const char *s, const char *opt)
{
    char *end;
    double p = strtod(s, &end);
    if (*s == '\0' || *end != '\0' || !(p >= 0.0 && p <= 1.0)) die("%s needs a probability in [0, 1]", opt);
    return p;
}

static void parse_uid(const char *s, uint8_t uid[8])
{
    int i;
    if (strlen(s) != 16) die("--uid needs 16 hex digits, got '%s'", s);
    for (i = 0; i < 8; i++) {
        char byte[3] = {s[2 * i], s[2 * i + 1], '\0'};
        char *end;
        unsigned long v = strtoul(byte, &end, 16);
        if (*end != '\0') die("--uid needs 16 hex digits, got '%s'", s);
        uid[i] = (uint8_t)v;
    }
}

static void parse_options(int argc, char **argv, options *o)
{
    int i;
    memset(o, 0, sizeof *o);
    o->use_pty = -1;
    o->seed = 1;
    o->name = "magcal-emulator";
    memcpy(o->uid, "MCEMU\x00\x00\x01", 8);
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        int takes = 1;
        if (strcmp(a, "--pty") == 0) { o->use_pty = 1; takes = 0; }
        else if (strcmp(a, "--stdio") == 0) { o->use_pty = 0; takes = 0; }
        else if (strcmp(a, "--realtime") == 0) { o->fast = 0; takes = 0; }
        else if (strcmp(a, "--fast") == 0) { o->fast = 1; takes = 0; }
        else if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) { usage(stdout); exit(0); }
        else if (v == NULL) { usage(stderr); die("option '%s' is unknown or lacks its value", a); }
        else if (strcmp(a, "--recording") == 0) o->recording = v;
        else if (strcmp(a, "--flash") == 0) o->flash_path = v;
        else if (strcmp(a, "--drop-bytes") == 0) o->drop_bytes = parse_probability(v, a);
        else if (strcmp(a, "--corrupt-frames") == 0) o->corrupt_frames = parse_probability(v, a);
        else if (strcmp(a, "--die-in-commit") == 0 || strcmp(a, "--die-in-reset") == 0) {
            char *end;
            long step = strtol(v, &end, 10);
            if (*end != '\0' || step < 1) die("%s needs a step number >= 1", a);
            if (strcmp(a, "--die-in-commit") == 0) o->die_in_commit = step;
            else o->die_in_reset = step;
        } else if (strcmp(a, "--seed") == 0) {
            char *end;
            o->seed = strtoull(v, &end, 10);
            if (*end != '\0') die("--seed needs an integer, got '%s'", v);
        } else if (strcmp(a, "--name") == 0) {
            if (strlen(v) > MCB_NAME_MAX) die("--name is limited to 32 bytes: '%s'", v);
            o->name = v;
        } else if (strcmp(a, "--uid") == 0) parse_uid(v, o->uid);
        else { usage(stderr); die("unknown option '%s'", a); }
        i += takes;
    }
    if (o->use_pty < 0) { usage(stderr); die("%s", "choose --pty or --stdio"); }
}

/* ---- random numbers (xorshift64*) --------------------------------------------------------- */

static unsigned long long g_rng_state;

static double rnd01(void)
{
    g_rng_state ^= g_rng_state >> 12;
    g_rng_state ^= g_rng_state << 25;
    g_rng_state ^= g_rng_state >> 27;
    return (double)((g_rng_state * 2685821657736338717ULL) >> 11) / 9007199254740992.0;
}

/* ---- recording ---------------------------------------------------------------------------- */

typedef struct {
    double t;
    int16_t accel[3], gyro[3], mag[3];
    int has_mag;
} row;

typedef struct {
    row *rows;
    size_t n;
    double period; /* recording duration plus one mean step: the loop length */
    uint16_t imu_rate_hz, mag_rate_hz;
} recording;

static int16_t to_counts(double value, float scale)
{
    double c = value / (double)scale;
    c = c < 0 ? c - 0.5 : c + 0.5; /* round half away from zero */
    if (c > 32767.0) return 32767;
    if (c < -32768.0) return -32768;
    return (int16_t)c;
}

static char *trim(char *s)
{
    char *e;
    while (*s == ' ' || *s == '\t') s++;
    e = s + strlen(s);
    while (e > s && (e[-1] == ' ' || e[-1] == '\t' || e[-1] == '\r' || e[-1] == '\n')) *--e = '\0';
    return s;
}

/* Splits on commas in place; returns the number of cells (at most max). */
static int split_cells(char *line, char **cells, int max)
{
    int n = 0;
    char *p = line;
    for (;;) {
        char *comma = strchr(p, ',');
        if (n == max) return max + 1;
        if (comma != NULL) *comma = '\0';
        cells[n++] = trim(p);
        if (comma == NULL) return n;
        p = comma + 1;
    }
}

static void bad_line(const char *path, long line, const char *problem)
{
    fprintf(stderr, PROG ": %s: line %ld: %s\n", path, line, problem);
    exit(2);
}

#define MAX_COLS 64
static const char *const k_required[10] = {"t", "ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz"};

static void load_recording(const char *path, recording *rec)
{
    FILE *f = fopen(path, "r");
    char line[4096];
    char *cells[MAX_COLS + 1];
    int col[10], ncols = 0, k;
    long lineno = 0;
    size_t cap = 0, mag_rows = 0;
    double first_mag_t = 0, last_mag_t = 0;

    if (f == NULL) die("cannot open the recording '%s'", path);
    memset(rec, 0, sizeof *rec);
    while (fgets(line, sizeof line, f) != NULL) {
        char *text;
        int n, i;
        lineno++;
        if (strchr(line, '\n') == NULL && !feof(f)) bad_line(path, lineno, "line longer than 4095 bytes");
        text = trim(line);
        if (text[0] == '\0' || text[0] == '#') continue;
        if (ncols == 0) { /* header */
            ncols = split_cells(text, cells, MAX_COLS);
            if (ncols > MAX_COLS) bad_line(path, lineno, "more than 64 columns");
            for (k = 0; k < 10; k++) {
                col[k] = -1;
                for (i = 0; i < ncols; i++) if (strcmp(cells[i], k_required[k]) == 0) col[k] = i;
                if (col[k] < 0) {
                    char msg[64];
                    snprintf(msg, sizeof msg, "the header lacks the column '%s'", k_required[k]);
                    bad_line(path, lineno, msg);
                }
            }
            continue;
        }
        n = split_cells(text, cells, MAX_COLS);
        if (n != ncols) {
            char msg[80];
            snprintf(msg, sizeof msg, "%d cells where the header has %d", n > MAX_COLS ? MAX_COLS : n, ncols);
            bad_line(path, lineno, msg);
        }
        if (rec->n == cap) {
            cap = cap ? 2 * cap : 1024;
            rec->rows = realloc(rec->rows, cap * sizeof *rec->rows);
            if (rec->rows == NULL) die("%s", "out of memory");
        }
        {
            row *r = &rec->rows[rec->n];
            double v[10];
            int empty_mag = 0;
            for (k = 0; k < 10; k++) {
                char *end;
                const char *cell = cells[col[k]];
                if (k >= 7 && cell[0] == '\0') { empty_mag++; v[k] = 0; continue; }
                v[k] = strtod(cell, &end);
                if (cell[0] == '\0' || *end != '\0' || !isfinite(v[k])) {
                    char msg[96];
                    snprintf(msg, sizeof msg, "column '%s' holds '%.40s', not a number", k_required[k], cell);
                    bad_line(path, lineno, msg);
                }
            }
            if (empty_mag != 0 && empty_mag != 3) bad_line(path, lineno, "mx, my, mz must be empty together");
            if (rec->n > 0 && v[0] <= rec->rows[rec->n - 1].t) bad_line(path, lineno, "time t does not increase");
            r->t = v[0];
            for (k = 0; k < 3; k++) {
                r->accel[k] = to_counts(v[1 + k], k_accel_scale);
                r->gyro[k] = to_counts(v[4 + k], k_gyro_scale);
                r->mag[k] = to_counts(v[7 + k], k_mag_scale);
            }
            r->has_mag = empty_mag == 0;
            if (r->has_mag) {
                if (mag_rows == 0) first_mag_t = r->t;
                last_mag_t = r->t;
                mag_rows++;
            }
            rec->n++;
        }
    }
    fclose(f);
    if (ncols == 0 || rec->n == 0) die("the recording '%s' has no header or no data rows", path);
    if (rec->n >= 2) {
        double span = rec->rows[rec->n - 1].t - rec->rows[0].t;
        rec->imu_rate_hz = (uint16_t)((double)(rec->n - 1) / span + 0.5);
        rec->period = span + span / (double)(rec->n - 1);
    } else {
        rec->imu_rate_hz = 100;
        rec->period = 0.01;
    }
    rec->mag_rate_hz = mag_rows >= 2 ? (uint16_t)((double)(mag_rows - 1) / (last_mag_t - first_mag_t) + 0.5)
                                     : rec->imu_rate_hz;
}

/* No recording: a still, level board at 100 Hz in a 48 uT field, magnetometer at 20 Hz. */
static void still_recording(recording *rec)
{
    size_t i;
    memset(rec, 0, sizeof *rec);
    rec->n = 100;
    rec->rows = calloc(rec->n, sizeof *rec->rows);
    if (rec->rows == NULL) die("%s", "out of memory");
    for (i = 0; i < rec->n; i++) {
        row *r = &rec->rows[i];
        r->t = (double)i * 0.01;
        r->accel[2] = to_counts(-9.80665, k_accel_scale);
        r->has_mag = i % 5 == 0;
        r->mag[0] = to_counts(20.0, k_mag_scale);
        r->mag[2] = to_counts(43.6, k_mag_scale);
    }
    rec->period = 1.0;
    rec->imu_rate_hz = 100;
    rec->mag_rate_hz = 20;
}

/* ---- flash file ------------------------------------------------------------------------- */

typedef struct {
    uint8_t mem[FLASH_SIZE];
    int fd;          /* -1: RAM only */
    int in_op;       /* set while a COMMIT (1) or FACTORY_RESET (2) request is being handled */
    long die_at[3];  /* flash step of the next COMMIT [1] / FACTORY_RESET [2] to die in; 0: disarmed */
    long steps;      /* flash steps of the current request */
} emu_flash;

static void flash_persist(emu_flash *f, uint32_t addr, size_t len)
{
    if (f->fd >= 0 && pwrite(f->fd, &f->mem[addr], len, (off_t)addr) != (ssize_t)len) {
        fprintf(stderr, PROG ": writing the flash file failed: %s\n", strerror(errno));
    }
}

/* Counts a flash step of a COMMIT or FACTORY_RESET; at the chosen one, does half of it and
 * dies like a power cut. */
static void maybe_die(emu_flash *f, uint32_t addr, const uint8_t *data, size_t len, int is_erase)
{
    size_t i;
    if (f->in_op == 0) return;
    ++f->steps;
    if (f->die_at[f->in_op] == 0 || f->steps != f->die_at[f->in_op]) return;
    for (i = 0; i < len / 2; i++) f->mem[addr + i] = is_erase ? 0xFF : (uint8_t)(f->mem[addr + i] & data[i]);
    flash_persist(f, addr, len);
    fprintf(stderr, PROG ": power cut during %s step %ld (%s at 0x%03lX)\n",
            f->in_op == 1 ? "commit" : "factory-reset", f->steps, is_erase ? "erase" : "write",
            (unsigned long)addr);
    _exit(99);
}

static int flash_read(void *ctx, uint32_t addr, uint8_t *buf, size_t len)
{
    emu_flash *f = ctx;
    if (addr + len > FLASH_SIZE) return -1;
    memcpy(buf, &f->mem[addr], len);
    return 0;
}

static int flash_write(void *ctx, uint32_t addr, const uint8_t *buf, size_t len)
{
    emu_flash *f = ctx;
    size_t i;
    if (addr + len > FLASH_SIZE) return -1;
    maybe_die(f, addr, buf, len, 0);
    for (i = 0; i < len; i++) f->mem[addr + i] &= buf[i]; /* NOR flash: programming clears bits */
    flash_persist(f, addr, len);
    return 0;
}

static int flash_erase(void *ctx, uint32_t addr, uint32_t len)
{
    emu_flash *f = ctx;
    if (addr + len > FLASH_SIZE || addr % SECTOR_SIZE != 0) return -1;
    maybe_die(f, addr, NULL, len, 1);
    memset(&f->mem[addr], 0xFF, len);
    flash_persist(f, addr, len);
    return 0;
}

static void open_flash(emu_flash *f, const char *path)
{
    struct stat st;
    memset(f->mem, 0xFF, sizeof f->mem);
    f->fd = -1;
    if (path == NULL) return;
    f->fd = open(path, O_RDWR | O_CREAT, 0644);
    if (f->fd < 0 || fstat(f->fd, &st) != 0) die("cannot open the flash file '%s'", path);
    if (st.st_size == 0) {
        flash_persist(f, 0, FLASH_SIZE); /* a new chip is erased */
    } else if (st.st_size != (off_t)FLASH_SIZE ||
               pread(f->fd, f->mem, FLASH_SIZE, 0) != (ssize_t)FLASH_SIZE) {
        die("the flash file '%s' is not a 512-byte emulator flash image", path);
    }
}

/* ---- transmit queue and fault injection ---------------------------------------------------- */

typedef struct {
    uint8_t buf[TX_CAP];
    size_t head, len; /* ring buffer */
    unsigned long dropped_frames;
} tx_queue;

static double g_drop_p, g_corrupt_p;

static void queue_frame(tx_queue *q, uint8_t *frame, size_t n)
{
    size_t i;
    if (n == 0) return;
    if (g_corrupt_p > 0 && rnd01() < g_corrupt_p && n > 1) {
        size_t at = (size_t)(rnd01() * (double)(n - 1)); /* never the delimiter */
        frame[at] ^= (uint8_t)(1u << (int)(rnd01() * 8.0));
    }
    if (q->len + n > TX_CAP) {
        q->dropped_frames++;
        return;
    }
    for (i = 0; i < n; i++) {
        if (g_drop_p > 0 && rnd01() < g_drop_p) continue;
        q->buf[(q->head + q->len) % TX_CAP] = frame[i];
        q->len++;
    }
}

/* Writes what the fd accepts now; returns -1 when the peer is gone. */
static int flush_queue(tx_queue *q, int fd)
{
    while (q->len > 0) {
        size_t chunk = q->len;
        ssize_t w;
        if (q->head + chunk > TX_CAP) chunk = TX_CAP - q->head;
        if (chunk > 4096) chunk = 4096;
        w = write(fd, &q->buf[q->head], chunk);
        if (w < 0) {
            if (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) return 0;
            return -1;
        }
        q->head = (q->head + (size_t)w) % TX_CAP;
        q->len -= (size_t)w;
    }
    return 0;
}

/* ---- main loop ------------------------------------------------------------------------ */

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

typedef struct {
    const recording *rec;
    size_t next;          /* row to send next */
    unsigned long loops;  /* completed passes through the recording */
    int16_t last_mag[3];
    double wall0, virt0;  /* realtime pacing: wall clock and virtual time at stream start */
} player;

static double virtual_time(const player *p)
{
    return (p->rec->rows[p->next].t - p->rec->rows[0].t) + (double)p->loops * p->rec->period;
}

static void next_sample(player *p, mcb_sample *s)
{
    const row *r = &p->rec->rows[p->next];
    double us = virtual_time(p) * 1e6 + 0.5;
    int k;
    s->timestamp_us = (uint32_t)(unsigned long long)us; /* device clock wraps at 2^32 */
    s->flags = r->has_mag ? 0 : MCP_SAMPLE_NO_NEW_MAG;
    for (k = 0; k < 3; k++) {
        s->accel[k] = r->accel[k];
        s->gyro[k] = r->gyro[k];
        if (r->has_mag) p->last_mag[k] = r->mag[k];
        s->mag[k] = p->last_mag[k];
    }
    if (++p->next == p->rec->n) {
        p->next = 0;
        p->loops++;
    }
}

static int open_pty(void)
{
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    int slave;
    struct termios tio;
    const char *path;
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0 || (path = ptsname(master)) == NULL)
        die("%s", "cannot open a pseudo-terminal");
    /* Raw mode on the slave before anyone opens it: no echo, no CR/LF translation. */
    slave = open(path, O_RDWR | O_NOCTTY);
    if (slave < 0 || tcgetattr(slave, &tio) != 0) die("cannot open the pty slave %s", path);
    cfmakeraw(&tio);
    tcsetattr(slave, TCSANOW, &tio);
    close(slave);
    printf("%s\n", path);
    fflush(stdout);
    return master;
}

int main(int argc, char **argv)
{
    options opt;
    recording rec;
    static emu_flash flash;
    static tx_queue txq;
    static mcb_board board;
    mcs_flash iface;
    mcb_identity id;
    mcp_decoder dec;
    player play;
    struct sigaction sa;
    int in_fd, out_fd, connected, stdin_flags = -1, stdout_flags = -1;
    const char *why = "signal";

    parse_options(argc, argv, &opt);
    g_rng_state = opt.seed * 0x9E3779B97F4A7C15ULL + 1;
    g_drop_p = opt.drop_bytes;
    g_corrupt_p = opt.corrupt_frames;
    if (opt.recording != NULL) load_recording(opt.recording, &rec);
    else still_recording(&rec);

    open_flash(&flash, opt.flash_path);
    flash.die_at[1] = opt.die_in_commit;
    flash.die_at[2] = opt.die_in_reset;
    memset(&iface, 0, sizeof iface);
    iface.read = flash_read;
    iface.write = flash_write;
    iface.erase = flash_erase;
    iface.ctx = &flash;
    iface.slot_addr[0] = 0;
    iface.slot_addr[1] = SECTOR_SIZE;
    iface.erase_size = SECTOR_SIZE;
    iface.write_size = WRITE_SIZE;

    memset(&id, 0, sizeof id);
    id.fw_major = 1;
    id.capabilities = MCP_CAP_CAN_STREAM | MCP_CAP_CAN_STORE | MCP_CAP_FACTORY_RESET;
    id.sensors = MCP_SENSOR_ACCEL | MCP_SENSOR_GYRO | MCP_SENSOR_MAG;
    id.accel_rate_hz = id.gyro_rate_hz = rec.imu_rate_hz;
    id.mag_rate_hz = rec.mag_rate_hz;
    id.accel_scale = k_accel_scale;
    id.gyro_scale = k_gyro_scale;
    id.mag_scale = k_mag_scale;
    memcpy(id.unique_id, opt.uid, 8);
    id.name_len = (uint8_t)strlen(opt.name);
    memcpy(id.name, opt.name, id.name_len);
    mcb_init(&board, &id, &iface);
    mcp_decoder_init(&dec);
    memset(&play, 0, sizeof play);
    play.rec = &rec;

    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: poll() returns EINTR */
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);

    if (opt.use_pty) {
        in_fd = out_fd = open_pty();
        fcntl(in_fd, F_SETFL, fcntl(in_fd, F_GETFL) | O_NONBLOCK);
        connected = 0;
    } else {
        in_fd = 0;
        out_fd = 1;
        stdin_flags = fcntl(0, F_GETFL);
        stdout_flags = fcntl(1, F_GETFL);
        fcntl(0, F_SETFL, stdin_flags | O_NONBLOCK);
        fcntl(1, F_SETFL, stdout_flags | O_NONBLOCK);
        connected = 1;
    }

    while (!g_stop) {
        struct pollfd pfd[2];
        int npfd, timeout = -1, rc;
        short in_ev;

        if (board.streaming) {
            if (opt.fast) timeout = txq.len < FAST_TX_LOW ? 0 : -1;
            else {
                double due = play.wall0 + (virtual_time(&play) - play.virt0) - now_s();
                timeout = due <= 0 ? 0 : (int)(due * 1000.0) + 1;
            }
        }
        if (!connected) timeout = 20; /* POLLHUP until the host opens the slave (see below) */
        pfd[0].fd = in_fd;
        pfd[0].events = POLLIN;
        pfd[0].revents = 0;
        npfd = 1;
        if (out_fd == in_fd) {
            if (txq.len > 0) pfd[0].events |= POLLOUT;
        } else if (txq.len > 0) {
            pfd[1].fd = out_fd;
            pfd[1].events = POLLOUT;
            pfd[1].revents = 0;
            npfd = 2;
        }
        rc = poll(pfd, (nfds_t)npfd, timeout);
        if (rc < 0 && errno != EINTR) { why = "poll failed"; break; }
        if (g_stop) break;
        in_ev = rc > 0 ? pfd[0].revents : 0;

        if (!connected) {
            if (in_ev & POLLHUP) {
                /* Nobody has the slave open yet. A pty master reports POLLHUP at once then, so
                 * poll() does not wait: sleep instead of spinning a CPU at 100 %. */
                struct timespec nap = {0, 20 * 1000 * 1000};
                nanosleep(&nap, NULL);
                continue;
            }
            connected = 1;
        }
        if (in_ev & POLLIN) {
            uint8_t buf[4096];
            ssize_t n = read(in_fd, buf, sizeof buf);
            ssize_t i;
            if (n == 0) { why = "end of input"; break; }
            if (n < 0 && errno != EAGAIN && errno != EINTR) { why = "host closed the port"; break; }
            for (i = 0; i < n; i++) {
                mcp_frame req;
                if (g_drop_p > 0 && rnd01() < g_drop_p) continue;
                if (mcp_decoder_feed(&dec, buf[i], &req) == MCP_FEED_FRAME) {
                    uint8_t reply[MCP_MAX_FRAME_ON_WIRE];
                    size_t m;
                    int was_streaming = board.streaming;
                    if (g_corrupt_p > 0 && rnd01() < g_corrupt_p) continue; /* as if its CRC failed */
                    flash.in_op = req.type == MCP_T_COMMIT ? 1 : req.type == MCP_T_FACTORY_RESET ? 2 : 0;
                    flash.steps = 0;
                    m = mcb_handle_frame(&board, &req, reply, sizeof reply);
                    if (flash.in_op && flash.steps > 0) flash.die_at[flash.in_op] = 0; /* only the next one */
                    flash.in_op = 0;
                    queue_frame(&txq, reply, m);
                    if (board.streaming && (!was_streaming || req.type == MCP_T_STREAM_START)) {
                        play.wall0 = now_s();
                        play.virt0 = virtual_time(&play);
                    }
                }
            }
        } else if ((in_ev & (POLLHUP | POLLERR)) && connected) {
            why = "host closed the port";
            break;
        }
        if (board.streaming) {
            uint8_t frame[MCP_MAX_FRAME_ON_WIRE];
            mcb_sample s;
            if (opt.fast) {
                while (txq.len < FAST_TX_LOW) {
                    next_sample(&play, &s);
                    queue_frame(&txq, frame, mcb_encode_sample(&board, &s, frame, sizeof frame));
                }
            } else {
                double t = now_s();
                int burst = 0;
                while (play.wall0 + (virtual_time(&play) - play.virt0) <= t && burst++ < 1000) {
                    size_t n;
                    next_sample(&play, &s);
                    n = mcb_encode_sample(&board, &s, frame, sizeof frame);
                    if (txq.len < RT_TX_HIGH) queue_frame(&txq, frame, n);
                    else txq.dropped_frames++; /* a full UART buffer: seq and counter show the gap */
                }
            }
        }
        if (txq.len > 0) { /* non-blocking: writes what the port takes now */
            if (flush_queue(&txq, out_fd) != 0) { why = "host closed the port"; break; }
        }
    }
    if (stdin_flags >= 0) fcntl(0, F_SETFL, stdin_flags);
    if (stdout_flags >= 0) {
        fcntl(1, F_SETFL, stdout_flags & ~O_NONBLOCK); /* end of input: still send the replies */
        flush_queue(&txq, 1);
        fcntl(1, F_SETFL, stdout_flags);
    }
    fprintf(stderr, PROG ": stopping (%s); decoder: %lu frames, %lu crc errors, %lu framing errors, "
                    "%lu oversize; %lu frames not sent\n",
            why, (unsigned long)dec.frames, (unsigned long)dec.crc_errors,
            (unsigned long)dec.framing_errors, (unsigned long)dec.oversize, txq.dropped_frames);
    if (flash.fd >= 0) close(flash.fd);
    free(rec.rows);
    return 0;
}
