/* The checks and the runner of the firmware's host tests (header only): CHECK counts a check
 * and prints the failing expression; run_tests runs each case, prints one line per case and a
 * summary, and returns the exit status. */
#ifndef CHECK_H
#define CHECK_H

#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>

static int failures, checks;

#define CHECK(c)                                                                              \
    do {                                                                                      \
        checks++;                                                                             \
        if (!(c)) {                                                                           \
            failures++;                                                                       \
            printf("  FAIL %s:%d: %s\n", __FILE__, __LINE__, #c);                             \
        }                                                                                     \
    } while (0)

typedef struct {
    const char *name;
    void (*fn)(void);
} test_case_t;

/* ``after_case`` (may be NULL): a further condition each case must leave true. */
static inline int run_tests(const char *suite, const test_case_t *cases, size_t n,
                            bool (*after_case)(void)) {
    int passed = 0, failed = 0;
    for (size_t i = 0; i < n; i++) {
        int before = failures;
        cases[i].fn();
        bool ok = failures == before && (after_case == NULL || after_case());
        printf("%s %s\n", ok ? "ok  " : "FAIL", cases[i].name);
        ok ? passed++ : failed++;
    }
    printf("%s (%d checks): %d passed, %d failed\n", suite, checks, passed, failed);
    return failed ? 1 : 0;
}

#endif
