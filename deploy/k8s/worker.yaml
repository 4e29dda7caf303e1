# Stateless rollout workers: scale freely (kubectl -n rpgpe scale deploy/rpgpe-worker --replicas=20).
# Each dials the coordinator's Service and keeps one worker session open; it listens on nothing
# but the health port. A worker that goes away is dropped when its session ends (or at the
# heartbeat timeout) and its chunks are sent elsewhere.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: rpgpe-worker
  namespace: rpgpe
  labels:
    app.kubernetes.io/name: rpgpe
    app.kubernetes.io/component: worker
    app.kubernetes.io/part-of: rpgpe
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: rpgpe
      app.kubernetes.io/component: worker
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 25%
      maxUnavailable: 25%
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rpgpe
        app.kubernetes.io/component: worker
        app.kubernetes.io/part-of: rpgpe
    spec:
      automountServiceAccountToken: false
      enableServiceLinks: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # Group of the Secret files below (mode 0440).
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: worker
          image: rpgpe
          imagePullPolicy: IfNotPresent
          command:
            - rpgpe-worker
          # No --name: a worker's default name is HOSTNAME-PID, and a pod's host name is the pod's
          # name. (Not --name $(POD_NAME): podman kube play does not expand $(VAR) in args, which
          # deploy/container-test.sh showed, and the default needs no downward API.)
          args:
            - --coordinator
            - rpgpe-coordinator:50051
            # 0: one rollout thread per CPU the container may use (its CPU limit, when it has one).
            - --threads
            - "0"
            - --auth-token-file
            - /etc/rpgpe/token/token
            - --tls-cert
            - /etc/rpgpe/tls/tls.crt
            - --tls-key
            - /etc/rpgpe/tls/tls.key
            - --tls-ca
            - /etc/rpgpe/tls/ca.crt
            - --tls-server-name
            - rpgpe-coordinator
            - --health-listen
            - 0.0.0.0:8081
          ports:
            - name: health
              containerPort: 8081
              protocol: TCP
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
              cpu: "1"
              memory: 256Mi
            limits:
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop:
                - ALL
          volumeMounts:
            - name: token
              mountPath: /etc/rpgpe/token
              readOnly: true
            - name: tls
              mountPath: /etc/rpgpe/tls
              readOnly: true
      volumes:
        - name: token
          secret:
            secretName: rpgpe-auth
            defaultMode: 0440
        - name: tls
          secret:
            secretName: rpgpe-tls
            defaultMode: 0440
