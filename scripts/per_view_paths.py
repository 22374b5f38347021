# Aggregates `eval registration --json` per-view outcomes by what placed each view.
import json, sys, collections
for f in sys.argv[1:]:
    m = json.load(open(f))['methods'][0]
    by = collections.defaultdict(lambda: collections.Counter())
    near = 0
    for v in m['per_view']:
        p = v['placed_by'] or '-'
        k = 'ok' if v['success'] else ('worse' if v['worse_than_not_moving'] else ('off' if v['registered'] else 'unregistered'))
        by[p][k] += 1
        if v['registered'] and not v['success'] and v['rotation_deg'] < 5 and v['translation_m'] < 0.2:
            near += 1
    print(f, '%d/%d' % (m['successes'], m['views']), 'near misses (<5°, 10-20 cm):', near)
    for p, c in sorted(by.items()):
        print('   %-26s' % p, dict(c))
