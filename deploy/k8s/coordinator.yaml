# The coordinator: one pod (it owns the SQLite job store, so never more than one; a StatefulSet
# stops the old pod before it starts the new one on an update) with a persistent volume for
# /var/lib/rpgpe, a headless Service for the StatefulSet and the Service `rpgpe-coordinator`
# that the workers and the CLI call.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: rpgpe-coordinator
  namespace: rpgpe
  labels:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: coordinator
    app.kubernetes.io/part-of: rpgpe
spec:
  serviceName: rpgpe-coordinator-headless
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: rpgpe
      app.kubernetes.io/component: coordinator
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rpgpe
        app.kubernetes.io/component: coordinator
        app.kubernetes.io/part-of: rpgpe
    spec:
      automountServiceAccountToken: false
      # No RPGPE_COORDINATOR_* service-link variables in the environment.
      enableServiceLinks: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: coordinator
          image: rpgpe
          imagePullPolicy: IfNotPresent
          command:
            - rpgpe-coordinator
          args:
            - --listen
            - 0.0.0.0:50051
            - --db
            - /var/lib/rpgpe/jobs.db
            - --auth-token-file
            - /etc/rpgpe/token/token
            - --tls-cert
            - /etc/rpgpe/tls/tls.crt
            - --tls-key
            - /etc/rpgpe/tls/tls.key
            - --tls-ca
            - /etc/rpgpe/tls/ca.crt
            # Plaintext, health service only: for the kubelet's gRPC probes below.
            - --health-listen
            - 0.0.0.0:8081
          env:
            # SQLite's temporary files, on the emptyDir below (the root file system is read-only).
            - name: SQLITE_TMPDIR
              value: /tmp
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
            - name: health
              containerPort: 8081
              protocol: TCP
          startupProbe:
            grpc:
              port: 8081
            periodSeconds: 2
            failureThreshold: 60
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          resources:
            requests:
              cpu: 500m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop:
                - ALL
          volumeMounts:
            - name: data
              mountPath: /var/lib/rpgpe
            - name: token
              mountPath: /etc/rpgpe/token
              readOnly: true
            - name: tls
              mountPath: /etc/rpgpe/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: token
          secret:
            secretName: rpgpe-auth
            defaultMode: 0440
        - name: tls
          secret:
            secretName: rpgpe-tls
            defaultMode: 0440
        - name: tmp
          emptyDir:
            sizeLimit: 256Mi
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: rpgpe
          app.kubernetes.io/component: coordinator
      spec:
        accessModes:
          - ReadWriteOnce
        resources:
          requests:
            storage: 1Gi
---
apiVersion: v1
kind: Service
metadata:
  name: rpgpe-coordinator-headless
  namespace: rpgpe
  labels:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: coordinator
    app.kubernetes.io/part-of: rpgpe
spec:
  clusterIP: None
  publishNotReadyAddresses: true
  selector:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
---
apiVersion: v1
kind: Service
metadata:
  name: rpgpe-coordinator
  namespace: rpgpe
  labels:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: coordinator
    app.kubernetes.io/part-of: rpgpe
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: coordinator
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
