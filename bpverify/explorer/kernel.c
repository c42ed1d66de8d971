/* The compiled kernel of bpverify's vector engine (one-word keys), in two parts:
 *
 * - bp_levels runs whole BFS levels while they are small. Ranks need no sorting: a level's states are
 *   expanded in rank order and each state's enabled events in index order, so the first time a
 *   successor key is met is by its least (parent rank, event), its least shortest trace, and new states
 *   are numbered in the order they are first met. The visited set is an open-addressing hash table of
 *   keys (-1: empty, linear probing) kept at most 80 % full.
 * - bp_expand expands one chunk of a large level for the arrays (vector._Run.expand): its successors
 *   sorted by key, each with its least (rank, event), for the sorted visited runs to filter.
 *
 * compiled.py builds this file with the system's C compiler on first use and calls it through ctypes;
 * the rules are vector.py's (and reference.py's).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { COMPLETE, HANDOFF, PAUSE, FAIL_FAST, MAX_STATES, MAX_MEMORY, NO_MEMORY };
enum { ASSERTION, DEADLOCK, HOT_TERMINAL };

typedef struct {
    /* the program's tables, borrowed (vector._Tables) */
    int64_t n_bthreads, n_events, event_words, packed, dense;
    const int64_t *shift, *mask, *radix, *size, *offset;
    int64_t n_req;
    const int64_t *req_bthread, *req_base, *req_word;
    const uint64_t *req_value;
    int64_t n_blk;
    const int64_t *blk_bthread, *blk_base, *blk_word;
    const uint64_t *blk_value;
    const uint8_t *fail_of;
    int64_t n_failers;
    const int64_t *failers;
    const uint8_t *hot_of;
    int64_t n_hot;
    const int64_t *hot_ids;
    const int64_t *n_movers, *mover_ptr, *slot_bthread, *slot_base, *slot_delta, *slot_key, *move_key,
        *move_delta;
    int64_t n_move_keys;
    /* the search, owned here: what one call of bp_levels leaves for the caller */
    int64_t *table;
    int64_t slots, count;    /* the table's slots; committed states */
    int64_t *frontier;
    int64_t n_frontier;      /* the last committed level's keys, in rank order */
    int64_t *links;
    int64_t n_links, cap_links; /* parent rank * E + event of each committed level's states */
    int64_t *sizes;
    int64_t n_sizes, cap_sizes; /* the committed levels' sizes */
    int64_t transitions;     /* of the levels whose successors were committed */
    int64_t found[12];       /* per property: level (0: the frontier given), rank, b-thread, key; -1 */
    int64_t *out_keys, *out_order;
    int64_t n_out, cap_out;  /* bp_expand's successors */
    int64_t *loc, *req, *blk, *tmp_keys, *tmp_order; /* scratch */
    int64_t cap_tmp;
} bp_search;

static const uint64_t MIX = 0x9E3779B97F4A7C15ull; /* Fibonacci hashing */

static int insert(int64_t *table, int64_t slots, int64_t key) {
    uint64_t i = (uint64_t)(((unsigned __int128)((uint64_t)key * MIX) * (uint64_t)slots) >> 64);
    for (;;) {
        int64_t k = table[i];
        if (k == key) return 0;
        if (k < 0) {
            table[i] = key;
            return 1;
        }
        if (++i == (uint64_t)slots) i = 0;
    }
}

/* The table grows by half once it would be 80 % full: it holds 10-15 bytes a state. */
static int grow_table(bp_search *s) {
    int64_t slots = s->slots + s->slots / 2, *bigger = malloc(slots * sizeof(int64_t));
    if (!bigger) return 0;
    memset(bigger, 0xff, slots * sizeof(int64_t));
    for (int64_t i = 0; i < s->slots; i++)
        if (s->table[i] >= 0) insert(bigger, slots, s->table[i]);
    free(s->table);
    s->table = bigger;
    s->slots = slots;
    return 1;
}

/* Grow *a to hold `need` (at least doubling *cap): 0 when memory ran out. */
static int reserve(int64_t **a, int64_t *cap, int64_t need) {
    if (need <= *cap) return 1;
    int64_t n = *cap * 2 > need ? *cap * 2 : need;
    int64_t *b = realloc(*a, n * sizeof(int64_t));
    if (!b) return 0;
    *a = b;
    *cap = n;
    return 1;
}

/* reserve for two arrays of one capacity. */
static int reserve_pair(int64_t **a, int64_t **b, int64_t *cap, int64_t need) {
    int64_t cap_b = *cap;
    return reserve(a, cap, need) && reserve(b, &cap_b, need);
}

/* sizeof(bp_search), for compiled.py to check its mirror of it. */
int64_t bp_struct_size(void) { return sizeof(bp_search); }

/* Free the hash table and the levels' buffers (the arrays go on). */
void bp_drop_levels(bp_search *s) {
    free(s->table);
    free(s->frontier);
    free(s->links);
    free(s->sizes);
    s->table = s->frontier = s->links = s->sizes = NULL;
    s->slots = s->n_frontier = s->n_links = s->cap_links = s->n_sizes = s->cap_sizes = 0;
}

/* Free bp_expand's buffers (between chunks: the arrays reuse the memory). */
void bp_drop_successors(bp_search *s) {
    free(s->out_keys);
    free(s->out_order);
    free(s->tmp_keys);
    free(s->tmp_order);
    s->out_keys = s->out_order = s->tmp_keys = s->tmp_order = NULL;
    s->n_out = s->cap_out = s->cap_tmp = 0;
}

void bp_free(bp_search *s) {
    bp_drop_levels(s);
    bp_drop_successors(s);
    free(s->loc);
    free(s->req);
    free(s->blk);
    s->loc = s->req = s->blk = NULL;
}

/* Start a search at `key`: 0 when memory ran out. */
int bp_start(bp_search *s, int64_t key) {
    s->slots = 4096;
    s->table = malloc(s->slots * sizeof(int64_t));
    s->frontier = malloc(sizeof(int64_t));
    s->cap_links = s->cap_sizes = 16;
    s->links = malloc(s->cap_links * sizeof(int64_t));
    s->sizes = malloc(s->cap_sizes * sizeof(int64_t));
    s->loc = malloc((s->n_bthreads + 1) * sizeof(int64_t));
    s->req = malloc(s->event_words * sizeof(int64_t));
    s->blk = malloc(s->event_words * sizeof(int64_t));
    if (!s->table || !s->frontier || !s->links || !s->sizes || !s->loc || !s->req || !s->blk) {
        bp_free(s);
        return 0;
    }
    memset(s->table, 0xff, s->slots * sizeof(int64_t));
    insert(s->table, s->slots, key);
    s->frontier[0] = key;
    s->n_frontier = s->count = 1;
    return 1;
}

/* What b-thread slot k's mover adds to the key from local state `local`. */
static int64_t move(const bp_search *s, int64_t k, int64_t local) {
    if (s->dense) return s->slot_delta[s->slot_base[k] + local];
    int64_t q = local * s->n_events + s->slot_key[k], lo = 0, hi = s->n_move_keys;
    while (lo < hi) {
        int64_t mid = (lo + hi) / 2;
        if (s->move_key[mid] < q) lo = mid + 1;
        else hi = mid;
    }
    return lo < s->n_move_keys && s->move_key[lo] == q ? s->move_delta[lo] : 0;
}

/* The successor of `key` (decoded in s->loc) on event e. */
static int64_t successor(const bp_search *s, int64_t key, int64_t e) {
    for (int64_t k = s->mover_ptr[e], end = k + s->n_movers[e]; k < end; k++)
        key += move(s, k, s->loc[s->slot_bthread[k]]);
    return key;
}

static void record(bp_search *s, int kind, int64_t level, int64_t r, int64_t bthread, int64_t key) {
    int64_t *f = s->found + 4 * kind;
    f[0] = level, f[1] = r, f[2] = bthread, f[3] = key;
}

/* Decode `key` (rank r of `level`) into s->loc, record its violations of the properties in `want` not
 * found yet (then set *violated), and leave its enabled events in s->req: their number (0 for a failed
 * state, whose s->req is not its enabled events). */
static int64_t classify(bp_search *s, int64_t key, int64_t level, int64_t r, int64_t want, int *violated) {
    const int64_t B = s->n_bthreads, EW = s->event_words;
    int64_t *loc = s->loc, *req = s->req, *blk = s->blk;
    for (int64_t b = 0; b < B; b++)
        loc[b] = s->packed ? (key >> s->shift[b]) & s->mask[b] : key / s->radix[b] % s->size[b];
    int failed = 0;
    for (int64_t f = 0; f < s->n_failers && !failed; f++)
        failed = s->fail_of[s->offset[s->failers[f]] + loc[s->failers[f]]];
    if (failed && (want >> ASSERTION & 1) && s->found[4 * ASSERTION] < 0) {
        record(s, ASSERTION, level, r, -1, key);
        *violated = 1;
    }
    memset(req, 0, EW * sizeof(int64_t));
    memset(blk, 0, EW * sizeof(int64_t));
    for (int64_t c = 0; c < s->n_req; c++)
        req[s->req_word[c]] |= s->req_value[s->req_base[c] + loc[s->req_bthread[c]]];
    int any_req = 0;
    int64_t enabled = 0;
    for (int64_t w = 0; w < EW; w++) any_req |= req[w] != 0;
    if (failed) return 0;
    for (int64_t c = 0; c < s->n_blk; c++)
        blk[s->blk_word[c]] |= s->blk_value[s->blk_base[c] + loc[s->blk_bthread[c]]];
    for (int64_t w = 0; w < EW; w++) {
        req[w] &= ~blk[w];
        enabled += __builtin_popcountll((uint64_t)req[w]);
    }
    if (enabled) return enabled;
    if (any_req && (want >> DEADLOCK & 1) && s->found[4 * DEADLOCK] < 0) {
        record(s, DEADLOCK, level, r, -1, key);
        *violated = 1;
    }
    if ((want >> HOT_TERMINAL & 1) && s->found[4 * HOT_TERMINAL] < 0)
        for (int64_t k = 0; k < s->n_hot; k++) {
            int64_t h = s->hot_ids[k];
            if (s->hot_of[s->offset[h] + loc[h]]) {
                record(s, HOT_TERMINAL, level, r, h, key);
                *violated = 1;
                break;
            }
        }
    return 0;
}

/* Expand levels from the frontier until a level is committed empty (COMPLETE) or larger than `large`,
 * or the table holds more than `max_count` states (HANDOFF), or `pause` transitions were committed
 * (PAUSE). A level is not committed when fail fast found a violation in it (FAIL_FAST), or it would
 * pass `max_states` (-1: none; MAX_STATES) or `room` states in all (MAX_MEMORY). NO_MEMORY: malloc
 * failed, and the search cannot go on. `want` has bit k set for each property k still looked for. */
int bp_levels(bp_search *s, int64_t want, int64_t fail_fast, int64_t max_states, int64_t room, int64_t large,
              int64_t pause, int64_t max_count) {
    const int64_t EW = s->event_words, E = s->n_events > 0 ? s->n_events : 1;
    s->n_links = s->n_sizes = s->transitions = 0;
    memset(s->found, 0xff, sizeof s->found); /* -1: none found */
    for (int64_t level = 0;; level++) {
        const int64_t n = s->n_frontier;
        int64_t cap = n > 16 ? n : 16, m = 0, level_transitions = 0;
        int64_t *nxt = malloc(cap * sizeof(int64_t)), *nxt_link = malloc(cap * sizeof(int64_t));
        int generate = 1, violated = 0;
        if (!nxt || !nxt_link) goto no_memory;
        for (int64_t r = 0; r < n; r++) {
            const int64_t key = s->frontier[r];
            const int64_t enabled = classify(s, key, level, r, want, &violated);
            if (violated && fail_fast) generate = 0;
            level_transitions += enabled;
            if (!enabled || !generate) continue;
            while (5 * (s->count + m + enabled) > 4 * s->slots)
                if (!grow_table(s)) goto no_memory;
            if (!reserve_pair(&nxt, &nxt_link, &cap, m + enabled)) goto no_memory;
            for (int64_t w = 0; w < EW; w++)
                for (uint64_t x = (uint64_t)s->req[w]; x; x &= x - 1) {
                    const int64_t e = w * 64 + __builtin_ctzll(x), succ = successor(s, key, e);
                    if (insert(s->table, s->slots, succ)) {
                        nxt[m] = succ;
                        nxt_link[m] = r * E + e;
                        m++;
                    }
                }
        }
        int status = -1;
        if (violated && fail_fast) status = FAIL_FAST;
        else if (max_states >= 0 && s->count + m > max_states) status = MAX_STATES;
        else if (s->count + m > room) status = MAX_MEMORY;
        if (status >= 0) {
            free(nxt);
            free(nxt_link);
            return status;
        }
        for (int k = 0; k < 3; k++)
            if (s->found[4 * k] >= 0) want &= ~((int64_t)1 << k);
        if (!reserve(&s->links, &s->cap_links, s->n_links + m) || !reserve(&s->sizes, &s->cap_sizes, s->n_sizes + 1))
            goto no_memory;
        memcpy(s->links + s->n_links, nxt_link, m * sizeof(int64_t));
        s->n_links += m;
        s->sizes[s->n_sizes++] = m;
        s->count += m;
        s->transitions += level_transitions;
        free(s->frontier);
        free(nxt_link);
        s->frontier = nxt;
        s->n_frontier = m;
        if (m == 0) return COMPLETE;
        if (m > large || s->count > max_count) return HANDOFF;
        if (s->transitions >= pause) return PAUSE;
        continue;
    no_memory:
        free(nxt);
        free(nxt_link);
        return NO_MEMORY;
    }
}

/* Sort (keys, order) by key, stably (LSD radix, 11 bits a pass over the bits keys use), into place. */
static void sort_pairs(int64_t *keys, int64_t *order, int64_t *tk, int64_t *to, int64_t n) {
    enum { DIGIT = 11, RADIX = 1 << DIGIT };
    uint64_t top = 0;
    for (int64_t i = 0; i < n; i++) top |= (uint64_t)keys[i];
    int64_t count[RADIX];
    for (int shift = 0; shift < 64 && top >> shift; shift += DIGIT) {
        memset(count, 0, sizeof count);
        for (int64_t i = 0; i < n; i++) count[((uint64_t)keys[i] >> shift) & (RADIX - 1)]++;
        int64_t at = 0;
        for (int d = 0; d < RADIX; d++) {
            int64_t c = count[d];
            count[d] = at;
            at += c;
        }
        for (int64_t i = 0; i < n; i++) {
            int64_t j = count[((uint64_t)keys[i] >> shift) & (RADIX - 1)]++;
            tk[j] = keys[i];
            to[j] = order[i];
        }
        memcpy(keys, tk, n * sizeof(int64_t));
        memcpy(order, to, n * sizeof(int64_t));
    }
}

/* Expand the n states `keys` of ranks base.. of a level: classify them into s->found (level 0, ranks
 * from 0 in the chunk) and count their enabled events into s->transitions; when `generate`, leave
 * their distinct successors sorted in s->out_keys, each with its least order (rank * E + event) in
 * s->out_order (s->n_out of them). 0: no memory. */
int bp_expand(bp_search *s, const int64_t *keys, int64_t n, int64_t base, int64_t want, int64_t generate) {
    const int64_t EW = s->event_words, E = s->n_events > 0 ? s->n_events : 1;
    int violated = 0;
    int64_t m = 0;
    s->transitions = s->n_out = 0;
    memset(s->found, 0xff, sizeof s->found); /* -1: none found */
    for (int64_t r = 0; r < n; r++) {
        const int64_t enabled = classify(s, keys[r], 0, r, want, &violated);
        s->transitions += enabled;
        if (!enabled || !generate) continue;
        if (!reserve_pair(&s->out_keys, &s->out_order, &s->cap_out, m + enabled)) return 0;
        for (int64_t w = 0; w < EW; w++)
            for (uint64_t x = (uint64_t)s->req[w]; x; x &= x - 1) {
                const int64_t e = w * 64 + __builtin_ctzll(x);
                s->out_keys[m] = successor(s, keys[r], e);
                s->out_order[m++] = (base + r) * E + e;
            }
    }
    if (!reserve_pair(&s->tmp_keys, &s->tmp_order, &s->cap_tmp, m)) return 0;
    sort_pairs(s->out_keys, s->out_order, s->tmp_keys, s->tmp_order, m);
    int64_t u = 0;  /* candidates come in increasing order, and the sort is stable: keep each key's first */
    for (int64_t i = 0; i < m; i++)
        if (i == 0 || s->out_keys[i] != s->out_keys[i - 1]) {
            s->out_keys[u] = s->out_keys[i];
            s->out_order[u++] = s->out_order[i];
        }
    s->n_out = u;
    return 1;
}
